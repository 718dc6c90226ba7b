"""The ``diffdrive`` domain: the differential-drive robot tracking a reference in its
arena, as dm_control tasks.

The physics is the world of :func:`tracking.plants.world.build_spec` (the MJCF of ``models/`` plus
the scenario's walls and obstacles) dressed in dm_control's common materials, skybox and
visual settings (the robot's shell is material ``self``, its heading marker ``effector``),
compiled once and wrapped without an XML copy. ``Physics`` and ``Track`` are thin views of
the one MuJoCo plant, :class:`tracking.plants.mujoco_plant.MujocoPlant` (which documents the control
step, collisions, clearance and the noise injection): the same plant as ``--sim mujoco``, so
with the same start, seed and controls the two give the same trajectory, bit for bit.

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

An episode starts at a collision-free pose drawn from the task's ``random`` around the
scenario's ``robot.start`` (dm_control's habit: every reset a new initial state), or exactly
at ``robot.start`` with ``random_start=False`` (the report's fixed start, as ``tracking run``
has it). It lasts the scenario's duration (``time_limit`` overrides it) and never terminates
early; the discount is 1. With ``visualize_reward=True`` the materials ``self``, ``effector``
and ``target`` blend towards their ``*_highlight`` colours with the reward, as in
dm_control's suite.
"""

from __future__ import annotations

import collections
import copy
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from tracking.plants._mujoco import GLError, gl_help  # chooses MUJOCO_GL before dm_control reads it

try:
    from dm_control import mujoco
except ImportError as _exc:
    if _exc.name is not None:  # a missing module, not dm_control's GL backend failing
        raise
    raise GLError(gl_help(f"dm_control: {_exc}")) from None

from dm_control.rl import control
from dm_control.suite import base, common
from dm_control.utils import containers, rewards
from dm_env import specs

from tracking.core.errors import OptionError
from tracking.plants._mujoco import mujoco as mj
from tracking.plants.base import draw_noise
from tracking.plants.mujoco_plant import MujocoPlant, plant_scenario, substeps_of
from tracking.plants.wheels import WheelGeometry
from tracking.plants.world import build_spec
from tracking.problem.dynamics import error_state, stage_cost, wrap_angle
from tracking.problem.scenario import ArenaConfig, Scenario, load_scenario

SUITE = containers.TaggedTasks()

PREVIEW_STEPS = 10  # reference points ahead in the observation (the CEC horizon)
OBSTACLE_COUNT = 2  # nearest obstacles in the observation
REWARD_BOUND = 0.1  # tracking error [m + rad] that still earns the full reward
REWARD_MARGIN = 1.0  # [m + rad] beyond the bound where the reward has fallen to 0.1
START_POSITION_SPREAD = 0.3  # random start: offset radius [m] around robot.start
START_HEADING_SPREAD = 0.5  # random start: heading offset half-width [rad]
START_CLEARANCE = 0.05  # random start: free space [m] kept around the footprint
_START_TRIES = 1000
# dm_control's conventions: the robot's body in material ``self``, its heading marker in
# ``effector`` (the reward colours both, and ``target``, with visualize_reward=True).
ROBOT_MATERIALS = {"chassis_visual": "self", "deck_visual": "decoration",
                   "heading_visual": "effector"}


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
    scenario = plant_scenario(scenario)  # the MuJoCo plant's view: the footprint radius
    physics = Physics.from_scenario(scenario)
    n_sub_steps = physics.plant().substeps
    limit = scenario.steps * scenario.dt if time_limit is None else float(time_limit)
    if not limit > 0:
        raise OptionError("time_limit", f"must be > 0 s, got {time_limit}")
    steps = math.inf
    if math.isfinite(limit):
        # dm_control ends the episode once steps >= limit / control_timestep: ask for half a
        # step less than the whole number of steps, so float rounding cannot add a step.
        steps = math.ceil(limit / scenario.dt - 1e-9)
        limit = (steps - 0.5) * physics.timestep() * n_sub_steps
    task = Track(scenario, noise=noise, normalised_actions=normalised, random=random,
                 episode_steps=steps, **task_options)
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


def dress(spec: mj.MjSpec) -> mj.MjSpec:
    """Give a world of :func:`tracking.plants.world.build_spec` dm_control's common look: its
    textures and materials (``grid``, ``self``, ``self_default``, ``self_highlight``,
    ``effector``, ``target``, …; a name the scene already has takes dm_control's values),
    its skybox and visual settings, and the robot's visual geoms in ``ROBOT_MATERIALS``."""
    for key in ("./common/materials.xml", "./common/skybox.xml"):
        for el in ET.fromstring(common.ASSETS[key]).find("asset"):
            _asset(spec, el)
    visual = ET.fromstring(common.ASSETS["./common/visual.xml"]).find("visual")
    light = visual.find("headlight")
    for attr in ("ambient", "diffuse", "specular"):
        setattr(spec.visual.headlight, attr, _floats(light.get(attr)))
    spec.visual.map.znear = float(visual.find("map").get("znear"))
    spec.visual.quality.shadowsize = int(visual.find("quality").get("shadowsize"))
    for geom, material in ROBOT_MATERIALS.items():
        spec.geom(geom).material = material
    return spec


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def _asset(spec: mj.MjSpec, el: ET.Element) -> None:
    name = el.get("name")
    if el.tag == "texture":
        tex = spec.texture(name) or spec.add_texture(name=name)
        tex.type = getattr(mj.mjtTexture, f"mjTEXTURE_{el.get('type').upper()}")
        tex.builtin = getattr(mj.mjtBuiltin, f"mjBUILTIN_{el.get('builtin').upper()}")
        tex.rgb1, tex.rgb2 = _floats(el.get("rgb1")), _floats(el.get("rgb2"))
        tex.width, tex.height = int(el.get("width")), int(el.get("height"))
        if el.get("mark"):
            tex.mark = getattr(mj.mjtMark, f"mjMARK_{el.get('mark').upper()}")
            tex.markrgb = _floats(el.get("markrgb"))
    elif el.tag == "material":
        mat = spec.material(name) or spec.add_material(name=name)
        mat.rgba = _floats(el.get("rgba", "1 1 1 1"))
        if el.get("texture"):
            mat.textures[int(mj.mjtTextureRole.mjTEXROLE_RGB)] = el.get("texture")
            mat.texrepeat = _floats(el.get("texrepeat", "1 1"))
            mat.texuniform = el.get("texuniform") == "true"
        mat.reflectance = float(el.get("reflectance", "0"))


_WORLDS: dict[tuple[str, str], mj.MjModel] = {}  # compiled worlds by scenario, kept a few
_WORLDS_KEPT = 16


def _compiled_world(scenario: Scenario) -> mj.MjModel:
    """A new copy of the scenario's dressed world, compiled once per scenario (compiling,
    the skybox's texture above all, is most of an environment's making)."""
    key = (scenario.name, scenario.fingerprint())
    model = _WORLDS.get(key)
    if model is None:
        if len(_WORLDS) >= _WORLDS_KEPT:
            _WORLDS.pop(next(iter(_WORLDS)))
        model = _WORLDS[key] = dress(build_spec(scenario)).compile()
    return copy.copy(model)


class Physics(mujoco.Physics):
    """Physics of the ``diffdrive`` domain: a view of the MuJoCo plant (:meth:`plant`, a
    :class:`tracking.plants.mujoco_plant.MujocoPlant` on this physics' model and data) with named
    accessors for the robot and its arena. ``step`` is the plant's
    :meth:`~tracking.plants.mujoco_plant.MujocoPlant.advance`, so the Environment's ``legacy_step``
    has no effect here; ``after_substep`` (None or a callable taking the physics) is called
    after each physics step, for videos of the motion between control steps."""

    after_substep = None

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Physics:
        """The scenario's world (:func:`tracking.plants.world.build_spec`, :func:`dress`), compiled
        once and wrapped as it is: no XML round trip, no second copy of the model."""
        from dm_control.mujoco.wrapper import MjModel

        physics = cls.from_model(MjModel(_compiled_world(scenario)))
        physics._dt = scenario.dt
        return physics

    def _make_rendering_contexts(self):
        """dm_control's GL context, a failure to make one being the one-line GL error."""
        try:
            return super()._make_rendering_contexts()
        except Exception as exc:  # EGL/OSMesa failures surface as many exception types
            raise GLError(gl_help(f"{type(exc).__name__}: {exc}")) from None

    def plant(self) -> MujocoPlant:
        """The plant on this physics' model and data (rebuilt if either was replaced)."""
        model, data = self.model.ptr, self.data.ptr
        plant = getattr(self, "_plant_cache", None)
        if plant is None or plant.model is not model or plant.data is not data:
            dt = getattr(self, "_dt", None)
            substeps = None if dt is None else substeps_of(dt, float(model.opt.timestep),
                                                           "time.dt")
            plant = MujocoPlant(model, data, substeps)
            self._plant_cache = plant
        return plant

    @property
    def contact_substeps(self) -> int:
        """Physics states of the last control step in contact with the arena."""
        return self.plant().contact_substeps

    def step(self, nstep: int = 1) -> None:
        """Advance ``nstep`` physics steps with the control held
        (:meth:`MujocoPlant.advance`); the task's ``after_step`` ends the control step."""
        plant = self.plant()
        plant.after_substep = (None if self.after_substep is None
                               else (lambda: self.after_substep(self)))
        with self.check_invalid_state():
            plant.advance(nstep)

    # ------------------------------------------------------------------ the robot

    def pose(self) -> np.ndarray:
        """(x [m], y [m], θ [rad]) of the chassis frame (mid-axle), θ wrapped to [-π, π)."""
        return self.plant().pose()

    def set_pose(self, pose) -> None:
        """Put the chassis at (x, y, θ), on the floor (the model's rest height), at rest.
        Call inside ``reset_context()``, or call ``forward()`` after."""
        self.plant().set_pose(pose)

    def twist(self) -> np.ndarray:
        """Measured body twist: forward speed [m/s] and yaw rate [rad/s] of the chassis."""
        return self.plant().twist()

    def wheel_speeds(self) -> np.ndarray:
        """Measured (left, right) wheel speeds [rad/s]."""
        return self.plant().wheel_speeds()

    def wheels(self) -> WheelGeometry:
        """The wheel-speed mapper read from this model (radius, track, motor ranges)."""
        return self.plant().wheels

    def set_twist(self, v: float, w: float) -> None:
        """Command body twist (v [m/s], ω [rad/s]): the wheel speeds of the mapper, scaled
        into the motors' range with the curvature kept."""
        self.plant().command((v, w))

    def inject_pose_noise(self, w: np.ndarray) -> None:
        """Move the chassis by the noise (Δx, Δy, Δθ), as the plant does."""
        self.plant().inject(w)
        self.forward()

    def footprint_radius(self) -> float:
        """Radius [m] of the robot's bumper about the tracked point."""
        return self.plant().footprint_radius

    # ------------------------------------------------------------------ the arena

    def arena(self) -> ArenaConfig:
        """The arena as this model has it: the obstacle cylinders' centres and radii and
        the walls' inner faces, read from the compiled geoms."""
        return self.plant().arena

    def clearances(self, radius: float = 0.0) -> np.ndarray:
        """Signed clearance [m] of the tracked point, less ``radius``, to each obstacle,
        then to the walls xmin, xmax, ymin, ymax (negative: inside)."""
        return self.arena().clearances(self.pose()[:2], radius)

    def clearance(self, radius: float = 0.0) -> float:
        """The smallest of :meth:`clearances` [m]."""
        return float(self.clearances(radius).min())

    def obstacle_vectors(self, position=None) -> np.ndarray:
        """(n_obstacles, 2): world-frame vectors [m] from the tracked point (or
        ``position``) to the nearest point of each obstacle's rim."""
        plant = self.plant()
        p = plant.pose()[:2] if position is None else position
        obstacles = plant.obstacles
        to_centre = obstacles[:, :2] - p
        dist = np.sqrt(np.einsum("ij,ij->i", to_centre, to_centre))[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(dist > 0, (dist - obstacles[:, 2:3]) / dist, 0.0)
        return to_centre * scale

    def wall_vectors(self, position=None) -> np.ndarray:
        """(4, 2): world-frame vectors [m] from the tracked point (or ``position``) to the
        nearest point of the walls at xmin, xmax, ymin, ymax."""
        plant = self.plant()
        x, y = plant.pose()[:2] if position is None else position
        xmin, xmax, ymin, ymax = plant.arena.bounds
        return np.array([[xmin - x, 0.0], [xmax - x, 0.0], [0.0, ymin - y], [0.0, ymax - y]])


# --------------------------------------------------------------------------- the task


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
      random: an int seed, a ``numpy.random.RandomState`` or None. It seeds the random
        start (``self.random``, dm_control's habit) and the noise: with an int seed the
        noise of the first episode is the one of ``MujocoSimulator.reset(seed)``, and the
        noise stream continues from episode to episode. :meth:`reseed` starts both anew.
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
        self.episode_steps = episode_steps
        self.noise_rng = np.random.default_rng(noise_seed)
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
        """Start the random start and the noise streams anew from ``seed``, as a fresh task
        with ``random=seed`` would have them."""
        self._random = np.random.RandomState(seed)
        self.noise_rng = np.random.default_rng(seed)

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
        would inject a noise draw at the reset; the reward colours are set here.)"""
        self._k = 0
        self.stage_cost = 0.0
        self.control = np.zeros(2)
        self.collided = False
        self.contact_substeps = 0
        physics.plant().contact_substeps = 0
        if self.random_start:
            physics.set_pose(self._random_start(physics))
        base.Task.after_step(self, physics)  # dm_control's reward colours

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


__all__ = ["SUITE", "Physics", "Track"]
