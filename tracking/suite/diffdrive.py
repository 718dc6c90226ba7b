"""The ``diffdrive`` domain: the differential-drive robot tracking a reference in its
arena, as dm_control tasks.

The physics is the world of :func:`tracking.world.build_spec` (the MJCF of ``models/`` plus
the scenario's walls and obstacles), compiled once and wrapped without an XML copy; a control
step is the one of ``--sim mujoco`` (:mod:`tracking.sim.mujoco_sim`): (v, ω) mapped to wheel
speeds by :class:`tracking.wheels.WheelGeometry`, held for ``time.dt`` of physics, contacts
with obstacles and walls counted in every physics step, then the scenario's noise injected
into the chassis pose. With the same seed and the same controls the two give the same
trajectory, bit for bit.

Action (``action_spec``), shape (2,), float64:

=====  ======================  ==========================  ====================
index  physical-unit tasks     ``*_normalised`` tasks      meaning
=====  ======================  ==========================  ====================
0      v in ``robot.v_range``  a in [-1, 1], v affinely    forward speed [m/s]
1      ω in ``robot.w_range``  a in [-1, 1], ω affinely    yaw rate [rad/s]
=====  ======================  ==========================  ====================

Actions outside the bounds are clipped to them (as MuJoCo clamps ``ctrl``); a non-finite or
misshapen action is a ``ValueError``. Wheel speeds beyond the motors' range are scaled down
together, keeping the curvature.

Observations (an ``OrderedDict`` of float64 arrays), at the control step k the robot is in:

===============  ==========  ============================================================
key              shape       value
===============  ==========  ============================================================
pose             (4,)        x [m], y [m], cos θ, sin θ of the chassis (mid-axle) frame
error            (4,)        p − r_k in the robot frame [m] (2), cos and sin of θ − α_k
preview          (N, 4)      r_{k+1..k+N} − p in the robot frame [m] (2), cos and sin of
                             α − θ: where the reference goes next (N = ``preview_steps``)
obstacles        (M, 2)      vector [m] in the robot frame to the nearest point of each of
                             the M nearest obstacles (M = min(``obstacle_count``, count))
walls            (4, 2)      vector [m] in the robot frame to the nearest point of the
                             walls at xmin, xmax, ymin, ymax
wheel_speeds     (2,)        measured left and right wheel speeds [rad/s]
===============  ==========  ============================================================

Reward, in [0, 1]: ``rewards.tolerance`` of the step's tracking error
‖p_k − r_k‖ + |wrap(θ_k − α_k)| (the summand of the ``tracking_error`` metric): 1 up to
``REWARD_BOUND``, a Gaussian tail falling to 0.1 at ``REWARD_MARGIN`` beyond it; 0 on a step
in which the robot touched an obstacle or a wall. The report's cost is not the reward: the
task exposes the realised stage cost ℓ(e_k, u_k) of the step just taken as
``env.task.stage_cost`` (with ``collided``, ``contact_substeps`` and ``control``).

An episode starts at the scenario's ``robot.start`` (or, with ``random_start=True``, at a
collision-free pose drawn around it from ``random``), lasts the scenario's duration
(``time_limit`` overrides it) and never terminates early; the discount is 1.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

# isort: off
import tracking._mujoco  # noqa: F401 - sets MUJOCO_GL (egl) before dm_control reads it
from dm_control import mujoco
# isort: on
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import containers, rewards
from dm_env import specs

from tracking.errors import OptionError
from tracking.model import error_state, stage_cost, wrap_angle
from tracking.scenario import ArenaConfig, Scenario, load_scenario
from tracking.sim.base import draw_noise
from tracking.sim.mujoco_sim import (
    chassis_pose,
    chassis_twist,
    free_joint_addresses,
    inject_pose_noise,
    step_counting_contacts,
)
from tracking.wheels import WheelGeometry
from tracking.world import (
    WALL_NAMES,
    WHEEL_JOINTS,
    WorldGeoms,
    build_model,
    footprint_radius,
    with_footprint,
    yaw_quat,
)

SUITE = containers.TaggedTasks()

PREVIEW_STEPS = 10  # reference points ahead in the observation (the CEC horizon)
OBSTACLE_COUNT = 2  # nearest obstacles in the observation
REWARD_BOUND = 0.1  # tracking error [m + rad] that still earns the full reward
REWARD_MARGIN = 1.0  # [m + rad] beyond the bound where the reward has fallen to 0.1
START_POSITION_SPREAD = 0.3  # random start: offset radius [m] around robot.start
START_HEADING_SPREAD = 0.5  # random start: heading offset half-width [rad]
START_CLEARANCE = 0.05  # random start: free space [m] kept around the footprint
_START_TRIES = 1000
_REWARD_MATERIAL = "shell"  # coloured by the reward with visualize_reward=True
_REWARD_RGBA = np.array([0.1, 0.8, 0.2, 1.0])


# --------------------------------------------------------------------------- tasks


def _environment(scenario: Scenario, noise: bool, normalised: bool, time_limit: float | None,
                 random: Any, environment_kwargs: dict | None,
                 **task_options: Any) -> control.Environment:
    """Physics, task and environment: one control step of the environment is the
    scenario's ``time.dt``; the episode lasts ``time_limit`` seconds (default: the
    scenario's duration), rounded up to whole control steps."""
    env_kwargs = dict(environment_kwargs or {})
    for key in ("control_timestep", "n_sub_steps"):
        if key in env_kwargs:
            raise OptionError(f"environment_kwargs.{key}", "the control period is the "
                              "scenario's time.dt; set it there")
    physics = Physics.from_scenario(scenario)
    scenario = with_footprint(scenario, physics.model.ptr)
    task = Track(scenario, noise=noise, normalised_actions=normalised, random=random,
                 **task_options)
    try:
        n_sub_steps = control.compute_n_steps(scenario.dt, physics.timestep())
    except ValueError:
        raise OptionError("time.dt", f"{scenario.dt} s is not a whole number of physics "
                          f"steps of {physics.timestep()} s") from None
    limit = scenario.steps * scenario.dt if time_limit is None else float(time_limit)
    if not limit > 0:
        raise OptionError("time_limit", f"must be > 0 s, got {time_limit}")
    if math.isfinite(limit):
        # dm_control ends the episode once steps >= limit / control_timestep: ask for half a
        # step less than the whole number of steps, so float rounding cannot add a step.
        steps = math.ceil(limit / scenario.dt - 1e-9)
        limit = (steps - 0.5) * physics.timestep() * n_sub_steps
    return control.Environment(physics, task, time_limit=limit, n_sub_steps=n_sub_steps,
                               **env_kwargs)


def _builtin(name: str, noise: bool, normalised: bool):
    def factory(time_limit: float | None = None, random: Any = None,
                environment_kwargs: dict | None = None, **task_options: Any):
        return _environment(load_scenario(name), noise, normalised, time_limit, random,
                            environment_kwargs, **task_options)

    kind = "normalised actions in [-1, 1]" if normalised else "actions (v, ω) in the ranges"
    factory.__doc__ = (f"The built-in scenario {name!r}, noise {'on' if noise else 'off'}, "
                       f"{kind}. Task options: see :class:`Track`.")
    return factory


for _name, _noise, _normalised, _tags in [
    ("lissajous", False, False, ("report",)),
    ("lissajous", True, False, ("report", "noisy")),
    ("circle", False, False, ()),
    ("circle", True, False, ("noisy",)),
    ("lissajous", False, True, ("benchmarking", "report")),
    ("lissajous", True, True, ("benchmarking", "report", "noisy")),
    ("circle", False, True, ("benchmarking",)),
    ("circle", True, True, ("benchmarking", "noisy")),
]:
    _task_name = _name + ("_noisy" if _noise else "") + ("_normalised" if _normalised else "")
    _factory = _builtin(_name, _noise, _normalised)
    _factory.__name__ = _factory.__qualname__ = _task_name
    SUITE.add(*_tags)(_factory)


@SUITE.add("custom")
def scenario(time_limit: float | None = None, random: Any = None,
             environment_kwargs: dict | None = None, *,
             scenario: str | Path | Scenario = "lissajous",
             overrides: dict[str, Any] | None = None, noise: bool = True,
             normalised_actions: bool = False, **task_options: Any) -> control.Environment:
    """Any scenario: a built-in name, a TOML file or a :class:`Scenario`, with dotted-key
    ``overrides`` as ``--set`` gives them (``{"cost.Q": 5}``); noise on by default, as for
    ``tracking run``. Task options: see :class:`Track`."""
    if isinstance(scenario, Scenario):
        if overrides:
            raise OptionError("overrides", "apply overrides when loading the scenario")
        sc = scenario
    else:
        sc = load_scenario(scenario, overrides)
    return _environment(sc, noise, normalised_actions, time_limit, random, environment_kwargs,
                        **task_options)


# --------------------------------------------------------------------------- physics


@dataclass(frozen=True)
class _Plant:
    """What the accessors read from a compiled world, computed once per model."""

    model: Any  # the mujoco.MjModel these facts are for
    qpos_adr: int
    qvel_adr: int
    arena_geom: np.ndarray
    wheels: WheelGeometry
    arena: ArenaConfig
    footprint_radius: float


class Physics(mujoco.Physics):
    """Physics of the ``diffdrive`` domain, with named accessors for the robot and its
    arena. ``step`` is the MuJoCo plant's: plain ``mj_step``s with the contacts counted
    (``contact_substeps``), so the Environment's ``legacy_step`` has no effect here;
    ``after_substep`` (None or a callable taking the physics) is called after each
    physics step, for videos of the motion between control steps."""

    after_substep = None
    contact_substeps = 0  # physics steps of the last ``step`` with an arena contact

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Physics:
        """The scenario's world (:func:`tracking.world.build_model`), compiled once and
        wrapped as it is: no XML round trip, no second copy of the model."""
        from dm_control.mujoco.wrapper import MjModel

        return cls.from_model(MjModel(build_model(scenario)))

    def _plant(self) -> _Plant:
        raw = self.model.ptr
        plant = getattr(self, "_plant_cache", None)
        if plant is None or plant.model is not raw:
            qpos_adr, qvel_adr = free_joint_addresses(raw)
            geoms = WorldGeoms.of(raw)
            plant = _Plant(raw, qpos_adr, qvel_adr, geoms.obstacle_mask(raw),
                           WheelGeometry.from_model(raw), _arena_of(raw, geoms),
                           footprint_radius(raw))
            self._plant_cache = plant
        return plant

    def step(self, nstep: int = 1) -> None:
        """Advance ``nstep`` physics steps with the control held, counting the steps with a
        robot contact on an obstacle or a wall (:func:`step_counting_contacts`)."""
        plant = self._plant()
        callback = None if self.after_substep is None else (lambda: self.after_substep(self))
        with self.check_invalid_state():
            self.contact_substeps = step_counting_contacts(
                plant.model, self.data.ptr, nstep, plant.arena_geom, callback)

    # ------------------------------------------------------------------ the robot

    def pose(self) -> np.ndarray:
        """(x [m], y [m], θ [rad]) of the chassis frame (mid-axle), θ wrapped to [-π, π)."""
        return chassis_pose(self.data.ptr, self._plant().qpos_adr)

    def set_pose(self, pose) -> None:
        """Put the chassis at (x, y, θ), on the floor (the model's rest height), at rest.
        Call inside ``reset_context()``, or call ``forward()`` after."""
        adr, dof = self._plant().qpos_adr, self._plant().qvel_adr
        x, y, th = (float(v) for v in pose)
        q = self.data.qpos
        q[adr:adr + 3] = (x, y, self.model.qpos0[adr + 2])
        q[adr + 3:adr + 7] = yaw_quat(th)
        self.data.qvel[dof:dof + 6] = 0.0

    def twist(self) -> np.ndarray:
        """Measured body twist: forward speed [m/s] and yaw rate [rad/s] of the chassis."""
        p = self._plant()
        return chassis_twist(p.model, self.data.ptr, p.qpos_adr, p.qvel_adr)

    def wheel_speeds(self) -> np.ndarray:
        """Measured (left, right) wheel speeds [rad/s]."""
        return self.named.data.qvel[list(WHEEL_JOINTS)].copy()

    def wheels(self) -> WheelGeometry:
        """The wheel-speed mapper read from this model (radius, track, motor ranges)."""
        return self._plant().wheels

    def set_twist(self, v: float, w: float) -> None:
        """Command body twist (v [m/s], ω [rad/s]): the wheel speeds of the mapper, scaled
        into the motors' range with the curvature kept."""
        np.copyto(self.data.ctrl, self._plant().wheels.command(v, w))

    def inject_pose_noise(self, w: np.ndarray) -> None:
        """Add noise (Δx, Δy, Δθ) to the chassis pose, as the MuJoCo simulator does."""
        p = self._plant()
        inject_pose_noise(p.model, self.data.ptr, p.qpos_adr, p.qvel_adr, w)

    def footprint_radius(self) -> float:
        """Ground-plane radius [m] of the robot's collision geoms about the tracked point."""
        return self._plant().footprint_radius

    # ------------------------------------------------------------------ the arena

    def arena(self) -> ArenaConfig:
        """The arena as this model has it: the obstacle cylinders' centres and radii and
        the walls' inner faces, read from the compiled geoms."""
        return self._plant().arena

    def clearances(self, radius: float = 0.0) -> np.ndarray:
        """Signed clearance [m] of the tracked point, less ``radius``, to each obstacle,
        then to the walls xmin, xmax, ymin, ymax (negative: inside)."""
        return self.arena().clearances(self.pose()[:2], radius)

    def clearance(self, radius: float = 0.0) -> float:
        """The smallest of :meth:`clearances` [m]."""
        return float(self.clearances(radius).min())

    def obstacle_vectors(self) -> np.ndarray:
        """(n_obstacles, 2): world-frame vectors [m] from the tracked point to the nearest
        point of each obstacle's rim."""
        obstacles = np.array(self.arena().obstacles, dtype=float).reshape(-1, 3)
        to_centre = obstacles[:, :2] - self.pose()[:2]
        dist = np.linalg.norm(to_centre, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(dist > 0, (dist - obstacles[:, 2:3]) / dist, 0.0)
        return to_centre * scale

    def wall_vectors(self) -> np.ndarray:
        """(4, 2): world-frame vectors [m] from the tracked point to the nearest point of
        the walls at xmin, xmax, ymin, ymax."""
        x, y = self.pose()[:2]
        xmin, xmax, ymin, ymax = self.arena().bounds
        return np.array([[xmin - x, 0.0], [xmax - x, 0.0], [0.0, ymin - y], [0.0, ymax - y]])


def _arena_of(model: Any, geoms: WorldGeoms) -> ArenaConfig:
    obstacles = tuple((float(model.geom_pos[g, 0]), float(model.geom_pos[g, 1]),
                       float(model.geom_size[g, 0])) for g in geoms.obstacles)
    face = {}
    for name, g in zip(WALL_NAMES, geoms.walls, strict=True):
        axis = 0 if name.startswith("wall_x") else 1
        inward = 1.0 if name.endswith("min") else -1.0
        face[name] = float(model.geom_pos[g, axis] + inward * model.geom_size[g, axis])
    return ArenaConfig(bounds=tuple(face[n] for n in WALL_NAMES), obstacles=obstacles)


def _to_robot_frame(vectors: np.ndarray, theta: float) -> np.ndarray:
    """Rotate world-frame vectors (..., 2) into the frame of a robot heading ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y], axis=-1)


# --------------------------------------------------------------------------- the task


class Track(base.Task):
    """Track the scenario's reference with the robot, clear of obstacles and walls.

    Args:
      scenario: the problem (reference, arena, ranges, noise σ, cost, dt, duration).
      noise: inject the scenario's state noise after every control step.
      normalised_actions: actions in [-1, 1]² mapped affinely onto the (v, ω) ranges.
      random_start: start each episode at a pose drawn from ``random`` around
        ``robot.start`` (within ``START_POSITION_SPREAD`` m, ``START_HEADING_SPREAD`` rad),
        with the footprint ``START_CLEARANCE`` m clear of obstacles and walls.
      preview_steps: reference points ahead in the ``preview`` observation (>= 1).
      obstacle_count: nearest obstacles in the ``obstacles`` observation (>= 0).
      random: an int seed, a ``numpy.random.RandomState`` or None. It seeds the random
        start (``self.random``, dm_control's habit) and the noise: with an int seed the
        noise of the first episode is the one of ``MujocoSimulator.reset(seed)``, and the
        noise stream continues from episode to episode.
    """

    def __init__(self, scenario: Scenario, noise: bool = True, normalised_actions: bool = False,
                 random_start: bool = False, preview_steps: int = PREVIEW_STEPS,
                 obstacle_count: int = OBSTACLE_COUNT, random: Any = None):
        if not isinstance(preview_steps, int) or preview_steps < 1:
            raise OptionError("preview_steps", f"must be an integer >= 1, got {preview_steps!r}")
        if not isinstance(obstacle_count, int) or obstacle_count < 0:
            raise OptionError("obstacle_count",
                              f"must be an integer >= 0, got {obstacle_count!r}")
        if isinstance(random, np.random.RandomState):
            noise_seed = int(random.randint(2**31 - 1))
        else:
            noise_seed = random
        super().__init__(random=random)
        self.scenario = scenario
        self.noise = bool(noise)
        self.normalised_actions = bool(normalised_actions)
        self.random_start = bool(random_start)
        self.preview_steps = preview_steps
        self.obstacle_count = obstacle_count
        self._noise_rng = np.random.default_rng(noise_seed)
        self._u_min = scenario.robot.u_min.astype(float)
        self._u_max = scenario.robot.u_max.astype(float)
        c = scenario.cost
        self._cost = (c.Q_matrix, c.q, c.R_matrix)
        self._k = 0
        self.stage_cost = 0.0  # ℓ(e_k, u_k) of the last step (0 before the first)
        self.control = np.zeros(2)  # (v, ω) applied in the last step [m/s, rad/s]
        self.collided = False  # the last step touched an obstacle or a wall
        self.contact_substeps = 0  # physics steps of the last step with such a contact
        self._shell_rgba: np.ndarray | None = None
        self.task_name = scenario.name  # "domain/task" when made by tracking.suite.load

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
        """Robot at the scenario's start (or a random free pose near it), step 0.

        (``base.Task.initialize_episode`` is not called: it runs ``after_step``, which here
        would inject a noise draw at the reset.)"""
        self._k = 0
        self.stage_cost = 0.0
        self.control = np.zeros(2)
        self.collided = False
        self.contact_substeps = 0
        if self.random_start:
            physics.set_pose(self._random_start(physics))
        self._show_reward(physics)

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
        physics.set_twist(u[0], u[1])

    def after_step(self, physics: Physics) -> None:
        """Read the contacts of the step, inject the noise, advance the step counter."""
        self.contact_substeps = int(physics.contact_substeps)
        self.collided = self.contact_substeps > 0
        if self.noise:
            physics.inject_pose_noise(draw_noise(self._noise_rng, self.scenario.noise.sigma))
        self._k += 1
        self._show_reward(physics)

    # ------------------------------------------------------------------ readings

    @property
    def step_index(self) -> int:
        """k: control steps taken in this episode; the robot is at state k."""
        return self._k

    def reference(self) -> np.ndarray:
        """(x, y, α) of the reference at the current step."""
        return self.scenario.reference.sample([self._k])[0]

    def error(self, physics: Physics) -> np.ndarray:
        """The error state e_k = (p − r_k, wrap(θ − α_k)), world frame (the report's)."""
        pose, ref = physics.pose(), self.reference()
        return error_state(pose, ref)

    def tracking_error(self, physics: Physics) -> float:
        """‖p − r_k‖ + |wrap(θ − α_k)|: this step's term of the ``tracking_error`` metric."""
        e = self.error(physics)
        return float(math.hypot(e[0], e[1]) + abs(e[2]))

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        """See the module docstring; every array is new (no memory shared across steps)."""
        x, y, th = physics.pose()
        refs = self.scenario.reference.sample(np.arange(self._k, self._k + self.preview_steps + 1))
        obs = collections.OrderedDict()
        obs["pose"] = np.array([x, y, math.cos(th), math.sin(th)])
        heading = wrap_angle(th - refs[0, 2])
        obs["error"] = np.concatenate([
            _to_robot_frame(np.array([x - refs[0, 0], y - refs[0, 1]]), th),
            [math.cos(heading), math.sin(heading)]])
        ahead = refs[1:]
        turn = ahead[:, 2] - th
        obs["preview"] = np.column_stack([
            _to_robot_frame(ahead[:, :2] - np.array([x, y]), th), np.cos(turn), np.sin(turn)])
        vectors = physics.obstacle_vectors()
        nearest = np.argsort(np.linalg.norm(vectors, axis=1), kind="stable")
        obs["obstacles"] = _to_robot_frame(vectors[nearest[:self.obstacle_count]], th).reshape(
            -1, 2)
        obs["walls"] = _to_robot_frame(physics.wall_vectors(), th)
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

    def _show_reward(self, physics: Physics) -> None:
        """With ``visualize_reward``, the chassis shell turns green with the reward."""
        if not self.visualize_reward:
            return
        rgba = physics.named.model.mat_rgba
        if self._shell_rgba is None:
            self._shell_rgba = rgba[_REWARD_MATERIAL].copy()
        blend = float(np.clip(self.get_reward(physics), 0.0, 1.0)) ** 4
        rgba[_REWARD_MATERIAL] = blend * _REWARD_RGBA + (1.0 - blend) * self._shell_rgba


__all__ = ["SUITE", "Physics", "Track"]
