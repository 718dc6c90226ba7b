"""The MuJoCo plant: the MJCF robot of ``models/`` in the scenario's arena, driven through
its wheel motors, with the scenario's state noise injected into the chassis pose.

One control step of ``scenario.dt``:

1. (v, ω) → left/right wheel speeds (:class:`tracking.wheels.WheelGeometry`, saturated to
   the motors' ctrlrange, curvature kept), held for ``dt / timestep`` physics steps;
2. a collision is flagged when, in any of those physics steps, a robot geom has a contact
   with an obstacle or wall geom;
3. the noise ``w ~ N(0, diag(σ)²)`` from the seeded ``self.rng`` is added to the chassis
   (x, y, yaw), the body-frame velocity kept;
4. the pose (x, y, θ) of body ``base`` (mid-axle) is reported, θ wrapped to [-π, π).

Controllers plan with :meth:`MujocoSimulator.prediction_model`, the model identified from
this MJCF (:mod:`tracking.identify`): the wheels' torque-limited response to a command
change is in it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking._mujoco import mujoco
from tracking.errors import OptionError
from tracking.model import wrap_angle
from tracking.plant_model import PlantModel
from tracking.scenario import Scenario
from tracking.sim.base import Simulator
from tracking.wheels import WheelGeometry
from tracking.world import (
    BASE_BODY,
    BASE_JOINT,
    SCENE_XML,
    WorldGeoms,
    build_model,
    footprint_radius,
    with_footprint,
)

FrameHook = Callable[["MujocoSimulator"], None]


@dataclass(frozen=True)
class MujocoOptions:
    """``--set mujoco.KEY=VALUE`` options."""

    timestep: float | None = None  # physics step [s]; None: the model's (5 ms)

    def __post_init__(self):
        if self.timestep is not None and not 0.0 < self.timestep <= 0.05:
            raise OptionError("timestep", f"must be in (0, 0.05] s, got {self.timestep}")


def yaw_of(quat: np.ndarray) -> float:
    """Heading (rotation about world z) of a unit quaternion (w, x, y, z), wrapped."""
    w, x, y, z = quat
    return float(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


# ---------------------------------------------------------------------- the plant's pieces
# Written once, used by MujocoSimulator and by the dm_control suite (tracking.suite), so
# both are the same plant.


def chassis_pose(data: mujoco.MjData, qpos_adr: int) -> np.ndarray:
    """(x, y, θ) of the chassis frame (mid-axle) from the free joint whose qpos starts at
    ``qpos_adr``, θ wrapped to [-π, π)."""
    q = data.qpos[qpos_adr:qpos_adr + 7]
    return np.array([q[0], q[1], wrap_angle(yaw_of(q[3:7]))])


def chassis_twist(model: mujoco.MjModel, data: mujoco.MjData, qpos_adr: int,
                  qvel_adr: int) -> np.ndarray:
    """Measured body twist (v, ω) of the chassis: forward speed of its frame [m/s] and yaw
    rate [rad/s], from the physics state (not from the wheels)."""
    th = chassis_pose(data, qpos_adr)[2]
    lin = data.qvel[qvel_adr:qvel_adr + 3]
    ang_local = data.qvel[qvel_adr + 3:qvel_adr + 6]
    rot = data.xmat[model.body(BASE_BODY).id].reshape(3, 3)
    yaw_rate = float((rot @ ang_local)[2])
    return np.array([math.cos(th) * lin[0] + math.sin(th) * lin[1], yaw_rate])


def step_counting_contacts(model: mujoco.MjModel, data: mujoco.MjData, substeps: int,
                           arena_geom: np.ndarray,
                           after_substep: Callable[[], None] | None = None) -> int:
    """Advance ``substeps`` physics steps with the current ``data.ctrl`` held; return how
    many of them ended with a contact that involves an arena geom (``arena_geom``: boolean
    per geom, :meth:`tracking.world.WorldGeoms.obstacle_mask`). Static arena geoms never
    touch each other, so any such contact is the robot touching an obstacle or a wall.
    ``after_substep`` (frame hooks) is called after every physics step."""
    hits = 0
    for _ in range(substeps):
        mujoco.mj_step(model, data)
        if data.ncon and arena_geom[data.contact.geom].any():
            hits += 1
        if after_substep is not None:
            after_substep()
    return hits


def inject_pose_noise(model: mujoco.MjModel, data: mujoco.MjData, qpos_adr: int,
                      qvel_adr: int, w: np.ndarray) -> None:
    """Add the state noise ``w = (Δx, Δy, Δθ)`` to the chassis: shift it by (Δx, Δy) and turn
    it by Δθ about the vertical through its frame origin; the world-frame velocity turns
    with it, so the body-frame motion is kept. Recomputes the derived quantities."""
    q = data.qpos[qpos_adr:qpos_adr + 7]
    q[0] += w[0]
    q[1] += w[1]
    half = 0.5 * float(w[2])
    turn = np.array([math.cos(half), 0.0, 0.0, math.sin(half)])
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, turn, q[3:7].copy())
    q[3:7] = quat / np.linalg.norm(quat)
    vel = data.qvel[qvel_adr:qvel_adr + 2]  # free joint: world-frame linear
    c, s = math.cos(w[2]), math.sin(w[2])
    vel[:] = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1])
    mujoco.mj_forward(model, data)


def free_joint_addresses(model: mujoco.MjModel) -> tuple[int, int]:
    """(qpos address, dof address) of the chassis free joint ``base``."""
    joint = model.joint(BASE_JOINT)
    return int(model.jnt_qposadr[joint.id]), int(model.jnt_dofadr[joint.id])


class MujocoSimulator(Simulator):
    """The differential-drive robot in MuJoCo. ``model``/``data`` are public for renderers
    and diagnostics; ``wheels`` is the mapper built from the model; ``geoms`` classifies
    geoms (robot, obstacles, walls)."""

    name = "mujoco"
    Options = MujocoOptions

    def __init__(self, scenario: Scenario, noise: bool = True,
                 options: MujocoOptions | None = None, scene_xml: str | Path = SCENE_XML):
        super().__init__(scenario, noise, options)
        self.scene_xml = scene_xml
        self.model = build_model(scenario, scene_xml)
        self.scenario = with_footprint(scenario, self.model)
        if self.options.timestep is not None:
            self.model.opt.timestep = self.options.timestep
        ts = float(self.model.opt.timestep)
        n = scenario.dt / ts
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise OptionError("mujoco.timestep", f"the control period time.dt = {scenario.dt} s "
                              f"is not a whole number of physics steps of {ts} s")
        self.substeps = int(round(n))
        self.data = mujoco.MjData(self.model)
        self.wheels = WheelGeometry.from_model(self.model)
        self.geoms = WorldGeoms.of(self.model)
        self._arena_geom = self.geoms.obstacle_mask(self.model)
        self._qpos, self._qvel = free_joint_addresses(self.model)
        self._hooks: list[list] = []  # [period_s, next frame index, callback]
        self.contact_substeps = 0  # physics steps of the last control step with a collision

    # ------------------------------------------------------------------ interface

    def reset(self, seed: int = 0) -> np.ndarray:
        self.rng = np.random.default_rng(seed)
        mujoco.mj_resetData(self.model, self.data)  # qpos0 = the scenario's start pose
        mujoco.mj_forward(self.model, self.data)
        self.collided = False
        self.contact_substeps = 0
        for hook in self._hooks:
            hook[1] = 0
        self._run_hooks()
        return self.pose()

    def step(self, u: np.ndarray) -> np.ndarray:
        self.data.ctrl[:] = self.wheels.command(u[0], u[1])
        hits = step_counting_contacts(self.model, self.data, self.substeps, self._arena_geom,
                                      self._run_hooks if self._hooks else None)
        self.contact_substeps = hits
        self.collided = hits > 0
        if self.noise:
            self.inject_pose_noise(self.sample_noise())
        return self.pose()

    def prediction_model(self) -> PlantModel:
        """The model identified from this plant's compiled MJCF (:mod:`tracking.identify`):
        the unicycle with the wheels' torque-limited response, fitted once per model and
        cached."""
        from tracking.identify import identified

        return identified(self.scenario, self.options.timestep, self.scene_xml).model

    # ------------------------------------------------------------------ the pieces

    @property
    def footprint_radius(self) -> float:
        """Ground-plane radius [m] of the robot's collision geoms about the tracked point
        (:func:`tracking.world.footprint_radius`): 0.098 m for models/diffdrive.xml.
        ``self.scenario.robot.radius`` is at least this (:func:`with_footprint`)."""
        return footprint_radius(self.model)

    def pose(self) -> np.ndarray:
        """(x, y, θ) of the chassis frame (mid-axle), θ wrapped to [-π, π)."""
        return chassis_pose(self.data, self._qpos)

    def inject_pose_noise(self, w: np.ndarray) -> None:
        """Shift the chassis by (Δx, Δy) and turn it by Δθ about the vertical through its
        frame origin; the velocity turns with it (:func:`inject_pose_noise`)."""
        inject_pose_noise(self.model, self.data, self._qpos, self._qvel, w)

    def wheel_speeds(self) -> np.ndarray:
        """Measured (ω_left, ω_right) [rad/s] of the wheel joints."""
        return np.array([self.data.joint(j).qvel[0] for j in ("left_wheel", "right_wheel")])

    def twist(self) -> np.ndarray:
        """Measured body twist (v, ω): forward speed of the chassis frame [m/s] and yaw rate
        [rad/s], from the physics state (not from the wheels)."""
        return chassis_twist(self.model, self.data, self._qpos, self._qvel)

    def add_frame_hook(self, period_s: float, callback: FrameHook) -> None:
        """Call ``callback(self)`` at physics times 0, period, 2·period, … (the first
        physics step at or past each), from inside the physics loop: for videos of the real
        motion between control steps. Times restart at each ``reset``."""
        if period_s <= 0:
            raise ValueError(f"frame period must be > 0, got {period_s}")
        self._hooks.append([float(period_s), 0, callback])

    def _run_hooks(self) -> None:
        now = self.data.time + 0.5 * self.model.opt.timestep
        for hook in self._hooks:
            while hook[1] * hook[0] <= now:
                hook[2](self)
                hook[1] += 1

    def close(self) -> None:
        self._hooks.clear()
