"""The task of the ``diffdrive`` domain, :class:`Track`: actions to (v, ω), the episode's
start, the noise, the observations and the reward (documented in
:mod:`tracking.interfaces.suite.diffdrive`), on the physics of
:mod:`tracking.interfaces.suite.physics`.

All randomness comes from the task's ``random`` (dm_control's convention): the random start
and, on a noisy task, each episode's noise stream, whose seed is drawn from ``random`` at the
episode's start. So a task whose ``random`` is in the same state at a reset (the same
``task_kwargs={"random": s}``, or shimmy's ``reset(seed=s)``, which installs a new
``RandomState(s)``) repeats the noisy episode.
"""

from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np
from dm_control.suite import base
from dm_control.utils import rewards
from dm_env import specs

from tracking.core.errors import OptionError
from tracking.interfaces.suite.physics import Physics
from tracking.plants.base import draw_noise
from tracking.problem.dynamics import error_state, stage_cost, wrap_angle
from tracking.problem.scenario import Scenario

PREVIEW_STEPS = 10  # reference points ahead in the observation (the CEC horizon)
OBSTACLE_COUNT = 2  # nearest obstacles in the observation
REWARD_BOUND = 0.1  # tracking error [m + rad] that still earns the full reward
REWARD_MARGIN = 1.0  # [m + rad] beyond the bound where the reward has fallen to 0.1
START_POSITION_SPREAD = 0.3  # random start: offset radius [m] around robot.start
START_HEADING_SPREAD = 0.5  # random start: heading offset half-width [rad]
START_CLEARANCE = 0.05  # random start: free space [m] kept around the footprint
_START_TRIES = 1000
_SEED_BOUND = 2**31 - 1  # noise seeds are drawn from [0, _SEED_BOUND)


def _fresh_state(seed: int) -> tuple[np.ndarray, int]:
    """The Mersenne Twister's key and position of a fresh ``RandomState(seed)``."""
    state = np.random.RandomState(seed).get_state()
    return state[1], state[2]


class Track(base.Task):
    """Track the scenario's reference with the robot, clear of obstacles and walls.

    Args:
      scenario: the problem (reference, arena, ranges, noise σ, cost, dt, duration).
      noise: inject the scenario's state noise after every control step.
      normalised_actions: actions in [-1, 1]² mapped affinely onto the (v, ω) ranges.
      random_start: start each episode at a pose drawn from ``random`` around
        ``robot.start`` (within ``START_POSITION_SPREAD`` m, ``START_HEADING_SPREAD`` rad),
        with the footprint ``START_CLEARANCE`` m clear of obstacles and walls (default);
        False: at ``robot.start`` exactly.
      preview_steps: reference points ahead in the ``preview`` observation (>= 1).
      obstacle_count: nearest obstacles in the ``obstacles`` observation (>= 0).
      random: an int seed, a ``numpy.random.RandomState`` or None: ``self.random``, the
        source of all of the task's randomness (dm_control's convention). Each episode
        draws its random start from it, then, with noise on, the seed of its noise stream
        (``noise_seed``; ``noise_rng`` is the stream). The one exception keeps the suite
        and ``tracking run --sim mujoco --seed s`` one: an episode that begins with
        ``random`` in the fresh state of ``RandomState(s)``, s the task's own seed
        (``random=s`` or :meth:`reseed`), takes s as its noise seed, so its noise is
        ``MujocoSimulator.reset(s)``'s. Either way the noise is a function of the state of
        ``random`` at the reset: the same state, the same noisy episode.
      episode_steps: control steps of an episode (the environment's time limit).
    """

    def __init__(self, scenario: Scenario, noise: bool = True, normalised_actions: bool = False,
                 random_start: bool = True, preview_steps: int = PREVIEW_STEPS,
                 obstacle_count: int = OBSTACLE_COUNT, random: Any = None,
                 episode_steps: float = math.inf):
        if not isinstance(preview_steps, int) or preview_steps < 1:
            raise OptionError("preview_steps", f"must be an integer >= 1, got {preview_steps!r}")
        if not isinstance(obstacle_count, int) or obstacle_count < 0:
            raise OptionError("obstacle_count",
                              f"must be an integer >= 0, got {obstacle_count!r}")
        super().__init__(random=random)
        # the task's own seed s: an episode starting from RandomState(s)'s fresh state
        # takes it as its noise seed (see ``random`` above)
        self._seed = int(random) if isinstance(random, int | np.integer) else None
        self.scenario = scenario
        self.noise = bool(noise)
        self.normalised_actions = bool(normalised_actions)
        self.random_start = bool(random_start)
        self.preview_steps = preview_steps
        self.obstacle_count = obstacle_count
        self.episode_steps = episode_steps
        self.noise_seed: int | None = None  # the seed of this episode's noise stream
        self.noise_rng = np.random.default_rng(self._seed)  # this episode's noise stream
        self._u_min = scenario.robot.u_min.astype(float)
        self._u_max = scenario.robot.u_max.astype(float)
        c = scenario.cost
        self._cost = (c.Q_matrix, c.q, c.R_matrix, c.heading)
        self._k = 0
        self.stage_cost = 0.0  # ℓ(e_k, u_k) of the last step (0 before the first)
        self.control = np.zeros(2)  # (v, ω) applied in the last step [m/s, rad/s]
        self.collided = False  # the last step touched an obstacle or a wall
        self.contact_substeps = 0  # physics steps of the last step with such a contact
        self.task_name = scenario.name  # "domain/task" when made by tracking.interfaces.suite.load

    def reseed(self, seed: int) -> None:
        """Start the task's randomness anew from ``seed``, as a fresh task with
        ``random=seed`` has it: the next episode's noise is ``MujocoSimulator.reset(seed)``'s."""
        self._seed = int(seed)
        self._random = np.random.RandomState(self._seed)

    # ------------------------------------------------------------------ actions

    def action_spec(self, physics: Physics) -> specs.BoundedArray:
        if self.normalised_actions:
            lo, hi = -np.ones(2), np.ones(2)
        else:
            lo, hi = self._u_min.copy(), self._u_max.copy()
        return specs.BoundedArray(shape=(2,), dtype=np.float64, minimum=lo, maximum=hi,
                                  name="v,omega")

    def control_from_action(self, action) -> np.ndarray:
        """(v, ω) for an action (clipped to the action bounds first)."""
        a = np.asarray(getattr(action, "continuous_actions", action), dtype=float)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 2 finite numbers (v, ω), got {action!r}")
        if self.normalised_actions:
            a = np.clip(a, -1.0, 1.0)
            return self._u_min + 0.5 * (a + 1.0) * (self._u_max - self._u_min)
        return np.clip(a, self._u_min, self._u_max)

    def action_from_control(self, u) -> np.ndarray:
        """The action that applies the control (v, ω): the inverse of
        :meth:`control_from_action` inside the bounds."""
        u = np.asarray(u, dtype=float)
        if self.normalised_actions:
            return 2.0 * (u - self._u_min) / (self._u_max - self._u_min) - 1.0
        return u.copy()

    # ------------------------------------------------------------------ life cycle

    def initialize_episode(self, physics: Physics) -> None:
        """Robot at the scenario's start (or a random free pose near it), step 0, and with
        noise on this episode's noise stream (see ``random`` in the class docstring).

        (``base.Task.initialize_episode`` is not called: it runs ``after_step``, which here
        would inject a noise draw at the reset; the reward colours are set here.)"""
        self._k = 0
        self.stage_cost = 0.0
        self.control = np.zeros(2)
        self.collided = False
        self.contact_substeps = 0
        physics.plant().contact_substeps = 0
        fresh = self.noise and self._seed is not None and self._is_fresh()
        if self.random_start:
            physics.set_pose(self._random_start(physics))
        if self.noise:  # a draw each episode, so the next one does not start fresh again
            drawn = int(self.random.randint(_SEED_BOUND))
            self.noise_seed = self._seed if fresh else drawn
            self.noise_rng = np.random.default_rng(self.noise_seed)
        base.Task.after_step(self, physics)  # dm_control's reward colours

    def _is_fresh(self) -> bool:
        """Whether ``random`` is in the state of a fresh ``RandomState`` of the task's seed."""
        key, pos = _fresh_state(self._seed)
        state = self.random.get_state()
        return state[0] == "MT19937" and state[2] == pos and np.array_equal(state[1], key)

    def _random_start(self, physics: Physics) -> np.ndarray:
        start = np.array(self.scenario.robot.start, dtype=float)
        keep = max(self.scenario.robot.radius, physics.footprint_radius()) + START_CLEARANCE
        arena = physics.arena()
        for _ in range(_START_TRIES):
            r = START_POSITION_SPREAD * math.sqrt(self.random.uniform())
            phi = self.random.uniform(-math.pi, math.pi)
            dth = self.random.uniform(-START_HEADING_SPREAD, START_HEADING_SPREAD)
            pose = start + np.array([r * math.cos(phi), r * math.sin(phi), dth])
            if arena.clearance(pose[:2], keep) >= 0.0:
                pose[2] = wrap_angle(pose[2])
                return pose
        raise OptionError("random_start", f"no free start within {START_POSITION_SPREAD} m "
                          f"of robot.start {list(start[:2])} in {_START_TRIES} draws")

    def before_step(self, action, physics: Physics) -> None:
        """Map the action to (v, ω), record the stage cost of this step, command the
        wheels."""
        u = self.control_from_action(action)
        e = self.error(physics)
        self.stage_cost = float(stage_cost(e, u, *self._cost))
        self.control = u
        physics.plant().command(u)

    def after_step(self, physics: Physics) -> None:
        """End the plant's control step (the noise, the end state's contacts), advance the
        step counter, colour by the reward."""
        w = draw_noise(self.noise_rng, self.scenario.noise.sigma) if self.noise else None
        self.contact_substeps = physics.plant().finish(w)
        self.collided = self.contact_substeps > 0
        self._k += 1
        base.Task.after_step(self, physics)

    # ------------------------------------------------------------------ readings

    @property
    def step_index(self) -> int:
        """k: control steps taken in this episode; the robot is at state k."""
        return self._k

    def _references(self, k: int, n: int) -> np.ndarray:
        """Reference poses of steps k .. k+n-1, from a table sampled once per task (the
        episode and its preview; beyond it, sampled on demand)."""
        table = getattr(self, "_ref_table", None)
        if table is None:
            horizon = self.episode_steps if math.isfinite(self.episode_steps) else 1000
            table = self._ref_table = self.scenario.reference.sample(
                np.arange(int(horizon) + self.preview_steps + 1))
        if k + n <= len(table):
            return table[k:k + n]
        return self.scenario.reference.sample(np.arange(k, k + n))

    def reference(self) -> np.ndarray:
        """(x, y, α) of the reference at the current step."""
        return self._references(self._k, 1)[0].copy()

    def error(self, physics: Physics) -> np.ndarray:
        """The error state e_k = (p − r_k, wrap(θ − α_k)), world frame (the report's);
        computed once per step and pose (reward, observation and stage cost share it)."""
        plant = physics.plant()
        key = (self._k, plant.data.qpos[plant.qpos_adr:plant.qpos_adr + 7].tobytes())
        cached = getattr(self, "_error_cache", None)
        if cached is None or cached[0] != key:
            cached = self._error_cache = (key, error_state(plant.pose(), self.reference()))
        return cached[1].copy()

    def tracking_error(self, physics: Physics) -> float:
        """‖p − r_k‖ + |wrap(θ − α_k)|: this step's term of the ``tracking_error`` metric."""
        e = self.error(physics)
        return float(math.hypot(e[0], e[1]) + abs(e[2]))

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        """See the module docstring; every array is new (no memory shared across steps)."""
        x, y, th = pose = physics.pose()
        refs = self._references(self._k, self.preview_steps + 1)
        c, s = math.cos(th), math.sin(th)
        to_robot = np.array([[c, -s], [s, c]])  # world-frame row vectors @ this: robot frame
        p = pose[:2]
        obs = collections.OrderedDict()
        obs["pose"] = np.array([x, y, c, s])
        heading = wrap_angle(th - refs[0, 2])
        ex, ey = (p - refs[0, :2]) @ to_robot
        obs["error"] = np.array([ex, ey, math.cos(heading), math.sin(heading)])
        turn = refs[1:, 2] - th
        preview = np.empty((len(refs) - 1, 4))
        preview[:, :2] = (refs[1:, :2] - p) @ to_robot
        preview[:, 2], preview[:, 3] = np.cos(turn), np.sin(turn)
        obs["preview"] = preview
        vectors = physics.obstacle_vectors(p)
        nearest = np.argsort(np.einsum("ij,ij->i", vectors, vectors), kind="stable")
        obs["obstacles"] = vectors[nearest[:self.obstacle_count]] @ to_robot
        obs["walls"] = physics.wall_vectors(p) @ to_robot
        obs["wheel_speeds"] = physics.wheel_speeds()
        return obs

    def get_reward(self, physics: Physics) -> float:
        """``tolerance`` of the tracking error, 0 on a collision step."""
        if self.collided:
            return 0.0
        return float(rewards.tolerance(self.tracking_error(physics), bounds=(0.0, REWARD_BOUND),
                                       margin=REWARD_MARGIN, sigmoid="gaussian",
                                       value_at_margin=0.1))

    def get_termination(self, physics: Physics) -> None:
        """Episodes run to the time limit."""
        return None


__all__ = ["OBSTACLE_COUNT", "PREVIEW_STEPS", "REWARD_BOUND", "REWARD_MARGIN",
           "START_CLEARANCE", "START_HEADING_SPREAD", "START_POSITION_SPREAD", "Track"]
