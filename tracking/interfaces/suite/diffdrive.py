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
has it). The noise comes from ``random`` too (:class:`~tracking.interfaces.suite.task.Track`
says how), so the same state of ``random`` at a reset gives the same noisy episode, as
shimmy's ``reset(seed=...)`` and Gymnasium's ``check_env`` expect. It lasts the
scenario's duration (``time_limit`` overrides it) and never terminates early; the
discount is 1. With ``visualize_reward=True`` the materials ``self``, ``effector`` and
``target`` blend towards their ``*_highlight`` colours with the reward, as in dm_control's
suite.

The module holds the domain's tasks; the physics is :mod:`tracking.interfaces.suite.physics`,
the task :mod:`tracking.interfaces.suite.task` (both re-exported here).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from dm_control.rl import control
from dm_control.utils import containers

from tracking.core.errors import OptionError
from tracking.interfaces.suite.physics import ROBOT_MATERIALS, Physics, dress
from tracking.interfaces.suite.task import (
    OBSTACLE_COUNT,
    PREVIEW_STEPS,
    REWARD_BOUND,
    REWARD_MARGIN,
    START_CLEARANCE,
    START_HEADING_SPREAD,
    START_POSITION_SPREAD,
    Track,
)
from tracking.plants.mujoco_plant import plant_scenario
from tracking.problem.scenario import Scenario, load_scenario

SUITE = containers.TaggedTasks()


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


__all__ = ["OBSTACLE_COUNT", "PREVIEW_STEPS", "REWARD_BOUND", "REWARD_MARGIN", "ROBOT_MATERIALS",
           "START_CLEARANCE", "START_HEADING_SPREAD", "START_POSITION_SPREAD", "SUITE",
           "Physics", "Track", "dress"]
