"""The MuJoCo plant, written once: building the world, one control step (wheel command,
physics, contacts, state noise), and the readings. ``--sim mujoco``
(:class:`tracking.plants.mujoco_sim.MujocoSimulator`) and the dm_control suite
(:mod:`tracking.interfaces.suite.diffdrive`: its ``Physics`` and ``Track``) are thin views of one
:class:`MujocoPlant`, so with the same seed and the same controls they give the same
trajectory, bit for bit.

One control step of ``scenario.dt`` (:meth:`MujocoPlant.step`):

1. :meth:`~MujocoPlant.command`: (v, ω) → left/right wheel speeds
   (:class:`tracking.plants.wheels.WheelGeometry`, saturated to the motors' ctrlrange, curvature
   kept), held for ``dt / timestep`` physics steps;
2. :meth:`~MujocoPlant.advance`: the physics steps;
3. :meth:`~MujocoPlant.finish`: the noise ``w ~ N(0, diag(σ)²)``, when on, moves the
   chassis (:meth:`~MujocoPlant.inject`), then the contacts of the end state are read.

**Collision.** The robot meets the arena only through its bumper, the cylinder geom
``bumper`` about the tracked point (mid-axle) whose radius is the footprint radius; wheels,
chassis and caster touch the floor only. A physics state is *in contact* when MuJoCo finds a
contact between the bumper and an obstacle or wall geom in it (penetration > 0).
``contact_substeps`` counts the states of the step in contact (the n states after its n
physics steps, the end state after the noise included); the step is a *collision* when it
is at least one.

**Clearance** of a position p is ``arena.clearance(p, radius)``: the signed distance from
the circle of that radius about p to the nearest obstacle or wall (negative: overlapping).
With ``radius`` the footprint radius (the scenario as this plant sees it,
:func:`plant_scenario`), it is the bumper's distance to the arena, so the two agree: a
state with negative clearance is in contact, and a step counted as a collision had a state
with clearance <= 0 (up to the contact solver's and the bumper's tilt tolerance, well under
a millimetre).

**Noise injection.** The noise is a disturbance that moves the chassis by (Δx, Δy) and turns
it by Δθ about the vertical through the tracked point, its body-frame velocity kept. It
moves the robot as a push would: along the straight segment to the displaced point, and a
wall or obstacle in the way stops it where the bumper meets it (where it already overlaps,
it cannot go deeper). Turning never changes the bumper's clearance. So the noise never
carries the robot into or through the arena; only the physics makes contact.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tracking.core.errors import OptionError, ScenarioError
from tracking.plants._mujoco import mujoco
from tracking.plants.wheels import WheelGeometry
from tracking.plants.world import (
    BASE_BODY,
    BASE_JOINT,
    MODELS_DIR,
    SCENE_XML,
    WALL_NAMES,
    WHEEL_JOINTS,
    WorldGeoms,
    build_model,
    footprint_radius,
    yaw_quat,
)
from tracking.problem.dynamics import wrap_angle
from tracking.problem.scenario import ArenaConfig, Scenario, start_problem


def yaw_of(quat: np.ndarray) -> float:
    """Heading (rotation about world z) of a unit quaternion (w, x, y, z), wrapped."""
    w, x, y, z = quat
    return float(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def free_joint_addresses(model: mujoco.MjModel) -> tuple[int, int]:
    """(qpos address, dof address) of the chassis free joint ``base``."""
    joint = model.joint(BASE_JOINT)
    return int(model.jnt_qposadr[joint.id]), int(model.jnt_dofadr[joint.id])


def chassis_pose(data: mujoco.MjData, qpos_adr: int) -> np.ndarray:
    """(x, y, θ) of the chassis frame (mid-axle) from the free joint whose qpos starts at
    ``qpos_adr``, θ wrapped to [-π, π)."""
    q = data.qpos[qpos_adr:qpos_adr + 7]
    return np.array([q[0], q[1], wrap_angle(yaw_of(q[3:7]))])


def arena_of(model: mujoco.MjModel, geoms: WorldGeoms) -> ArenaConfig:
    """The arena as a compiled world has it: obstacle cylinders' centres and radii, walls'
    inner faces, read from the geoms."""
    obstacles = tuple((float(model.geom_pos[g, 0]), float(model.geom_pos[g, 1]),
                       float(model.geom_size[g, 0])) for g in geoms.obstacles)
    face = {}
    for name, g in zip(WALL_NAMES, geoms.walls, strict=True):
        axis = 0 if name.startswith("wall_x") else 1
        inward = 1.0 if name.endswith("min") else -1.0
        face[name] = float(model.geom_pos[g, axis] + inward * model.geom_size[g, axis])
    return ArenaConfig(bounds=tuple(face[n] for n in WALL_NAMES), obstacles=obstacles)


@functools.cache
def robot_footprint() -> float:
    """Footprint radius [m] of the robot of ``models/diffdrive.xml`` (its bumper), from the
    robot model compiled on its own: the same for every arena."""
    return footprint_radius(mujoco.MjModel.from_xml_path(str(MODELS_DIR / "diffdrive.xml")))


def plant_scenario(scenario: Scenario) -> Scenario:
    """The scenario as this plant realises it, the explicit step before building a MuJoCo
    simulator or suite task: ``robot.radius`` raised to the footprint radius when the
    scenario's is smaller (the report's point robot, radius 0, is a 0.1 m bumper here), so
    controllers keep the body clear and clearance is the bumper's. A larger radius is kept
    (then clearance keeps that margin and is positive before contact)."""
    fp = robot_footprint()
    if scenario.robot.radius >= fp:
        return scenario
    robot = dataclasses.replace(scenario.robot, radius=fp)
    problem = start_problem(robot, scenario.arena)
    if problem:
        raise ScenarioError(scenario.source, "robot.start",
                            f"{problem}: the MuJoCo chassis does not fit there")
    return dataclasses.replace(scenario, robot=robot)


def check_plant_scenario(scenario: Scenario, who: str) -> None:
    """Refuse a scenario that skipped :func:`plant_scenario` (a programming error)."""
    fp = robot_footprint()
    if scenario.robot.radius < fp:
        raise ValueError(f"{who}: robot.radius {scenario.robot.radius:g} m is below the "
                         f"chassis footprint {fp:g} m: build it for "
                         "tracking.plants.plant_scenario('mujoco', scenario)")


def substeps_of(dt: float, timestep: float, key: str = "mujoco.timestep") -> int:
    """Physics steps of ``timestep`` in one control period ``dt`` (a whole number)."""
    n = dt / timestep
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise OptionError(key, f"the control period time.dt = {dt} s is not a whole number "
                          f"of physics steps of {timestep} s")
    return int(round(n))


class MujocoPlant:
    """One compiled world (``model``, ``data``) and what the control step needs of it, read
    once: the free joint's addresses, the wheel mapper, the geom classes, the arena and the
    footprint radius. ``substeps``: physics steps of one control step (None: not known, the
    caller passes them to :meth:`advance`). ``after_substep``: None or a callable with no
    argument, called after every physics step (videos of the motion between control
    steps). ``contact_substeps``: states in contact in the last control step."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, substeps: int | None = None):
        self.model = model
        self.data = data
        self.substeps = substeps
        self.qpos_adr, self.qvel_adr = free_joint_addresses(model)
        self.geoms = WorldGeoms.of(model)
        self.arena_geom = self.geoms.obstacle_mask(model)
        self.wheels = WheelGeometry.from_model(model)
        self.arena = arena_of(model, self.geoms)
        self.obstacles = np.array(self.arena.obstacles, dtype=float).reshape(-1, 3)  # cx, cy, r
        self.footprint_radius = footprint_radius(model)
        self._base_body = model.body(BASE_BODY).id
        self._wheel_dofs = [int(model.jnt_dofadr[model.joint(j).id]) for j in WHEEL_JOINTS]
        self.after_substep: Callable[[], None] | None = None
        self.contact_substeps = 0

    @classmethod
    def build(cls, scenario: Scenario, timestep: float | None = None,
              scene_xml: str | Path = SCENE_XML) -> MujocoPlant:
        """The scenario's world (:func:`tracking.plants.world.build_model`, from ``scene_xml``) with
        its own data; the physics step ``timestep`` (None: the model's) must divide
        ``scenario.dt``."""
        model = build_model(scenario, scene_xml)
        if timestep is not None:
            model.opt.timestep = timestep
        substeps = substeps_of(scenario.dt, float(model.opt.timestep))
        return cls(model, mujoco.MjData(model), substeps)

    # ------------------------------------------------------------------ the control step

    def reset(self) -> None:
        """The model's initial state (``qpos0``: the scenario's start pose), at rest."""
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        self.contact_substeps = 0

    def command(self, u) -> None:
        """Set the wheel motors for the body twist ``u = (v, ω)``."""
        self.data.ctrl[:] = self.wheels.command(u[0], u[1])

    def _in_contact(self) -> bool:
        """The contacts in ``data`` touch an arena geom (static arena geoms never touch each
        other, so any such contact is the bumper's)."""
        return bool(self.data.ncon) and bool(self.arena_geom[self.data.contact.geom].any())

    def advance(self, substeps: int | None = None) -> None:
        """Advance ``substeps`` (default: ``self.substeps``) physics steps with the command
        held; counts the states in contact after each but the last (whose contacts
        :meth:`finish` reads, after the noise). ``mj_step`` finds the contacts of the
        state it starts from, so the k-th step reads those of the state after step k-1."""
        n = self.substeps if substeps is None else substeps
        hits = 0
        hook = self.after_substep
        model, data = self.model, self.data
        for i in range(n):
            mujoco.mj_step(model, data)
            if i and data.ncon and self.arena_geom[data.contact.geom].any():
                hits += 1
            if hook is not None:
                hook()
        self.contact_substeps = hits

    def finish(self, noise: np.ndarray | None = None) -> int:
        """End the control step: inject ``noise`` (Δx, Δy, Δθ) when given, bring the derived
        quantities up to date, and count the end state's contacts. Returns
        ``contact_substeps``."""
        if noise is not None:
            self.inject(noise)
        mujoco.mj_forward(self.model, self.data)
        if self._in_contact():
            self.contact_substeps += 1
        return self.contact_substeps

    def step(self, u, noise: np.ndarray | None = None) -> int:
        """One control step: :meth:`command`, :meth:`advance`, :meth:`finish`."""
        self.command(u)
        self.advance()
        return self.finish(noise)

    def inject(self, w: np.ndarray) -> None:
        """Move the chassis by the noise ``w = (Δx, Δy, Δθ)`` as a push would (see the module
        docstring): the translation stops where the bumper meets an obstacle or a wall, the
        turn is about the tracked point, the world-frame velocity turns with the chassis.
        Call :meth:`finish` (or ``mj_forward``) after, for the derived quantities."""
        q = self.data.qpos[self.qpos_adr:self.qpos_adr + 7]
        p0 = q[0:2].copy()
        d = np.asarray(w[:2], dtype=float)
        q[0:2] = p0 + self._free_fraction(p0, d) * d
        half = 0.5 * float(w[2])
        turn = np.array([math.cos(half), 0.0, 0.0, math.sin(half)])
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, turn, q[3:7].copy())
        q[3:7] = quat / np.linalg.norm(quat)
        vel = self.data.qvel[self.qvel_adr:self.qvel_adr + 2]  # free joint: world-frame linear
        c, s = math.cos(w[2]), math.sin(w[2])
        vel[:] = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1])

    def _free_fraction(self, p0: np.ndarray, d: np.ndarray) -> float:
        """The largest s in [0, 1] such that the bumper moved along p0 + [0, s]·d never gets
        closer than min(0, its clearance at p0) to the arena: the first s at which the
        path meets a wall (a linear condition) or an obstacle (a quadratic one)."""
        r = self.footprint_radius
        floor = min(0.0, float(self.arena.clearance(p0, r)))
        xmin, xmax, ymin, ymax = self.arena.bounds
        limit = 1.0
        # walls: p0 + s·d stays within [min + r + floor, max - r - floor] on each axis
        for x0, dx, lo, hi in ((p0[0], d[0], xmin, xmax), (p0[1], d[1], ymin, ymax)):
            if dx < 0.0:
                limit = min(limit, (x0 - lo - r - floor) / -dx)
            elif dx > 0.0:
                limit = min(limit, (hi - r - floor - x0) / dx)
        # obstacles: |p0 + s·d - c| >= R + r + floor; the path enters at the smaller root
        dd = float(d @ d)
        if self.arena.obstacles and dd > 0.0:
            obs = np.asarray(self.arena.obstacles, dtype=float)
            m = p0 - obs[:, :2]
            rho = obs[:, 2] + r + floor
            b = m @ d
            disc = b * b - dd * (np.einsum("ij,ij->i", m, m) - rho * rho)
            hit = (disc > 0.0) & (b < 0.0)  # the line crosses the circle, ahead of p0
            if hit.any():
                enter = (-b[hit] - np.sqrt(disc[hit])) / dd
                limit = min(limit, float(enter.min()))
        return max(0.0, min(1.0, limit))

    # ------------------------------------------------------------------ readings

    def pose(self) -> np.ndarray:
        """(x, y, θ) of the chassis frame (mid-axle), θ wrapped to [-π, π)."""
        return chassis_pose(self.data, self.qpos_adr)

    def set_pose(self, pose) -> None:
        """Put the chassis at (x, y, θ), on the floor (the model's rest height), at rest.
        Call ``mj_forward`` after (dm_control: inside ``reset_context()``)."""
        adr, dof = self.qpos_adr, self.qvel_adr
        x, y, th = (float(v) for v in pose)
        q = self.data.qpos
        q[adr:adr + 3] = (x, y, self.model.qpos0[adr + 2])
        q[adr + 3:adr + 7] = yaw_quat(th)
        self.data.qvel[dof:dof + 6] = 0.0

    def twist(self) -> np.ndarray:
        """Measured body twist (v, ω) of the chassis: forward speed of its frame [m/s] and
        yaw rate [rad/s], from the physics state (not from the wheels)."""
        th = self.pose()[2]
        lin = self.data.qvel[self.qvel_adr:self.qvel_adr + 3]
        ang_local = self.data.qvel[self.qvel_adr + 3:self.qvel_adr + 6]
        rot = self.data.xmat[self._base_body].reshape(3, 3)
        yaw_rate = float((rot @ ang_local)[2])
        return np.array([math.cos(th) * lin[0] + math.sin(th) * lin[1], yaw_rate])

    def wheel_speeds(self) -> np.ndarray:
        """Measured (ω_left, ω_right) [rad/s] of the wheel joints."""
        return self.data.qvel[self._wheel_dofs].copy()

    def clearance(self, radius: float | None = None) -> float:
        """Signed clearance [m] of the tracked point's circle of ``radius`` (default: the
        footprint radius, the bumper) to the arena; negative: overlapping."""
        r = self.footprint_radius if radius is None else radius
        return float(self.arena.clearance(self.pose()[:2], r))


__all__ = ["MujocoPlant", "arena_of", "chassis_pose", "free_joint_addresses",
           "plant_scenario", "robot_footprint", "substeps_of", "yaw_of"]
