"""The low-level wheel-speed mapper of a differential drive: body twist (v, ω) to left and
right wheel angular velocities and back, with the geometry read from the compiled model.

    ω_left  = (v − ω·b/2) / r        v = r·(ω_right + ω_left) / 2
    ω_right = (v + ω·b/2) / r        ω = r·(ω_right − ω_left) / b

with r the wheel radius and b the track width. Wheel speeds beyond the actuators'
``ctrlrange`` are scaled down together, so the commanded curvature ω/v is kept and only the
speed along the arc is lost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.plants._mujoco import mujoco
from tracking.plants.world import MOTORS, WHEEL_BODIES, WHEEL_COLLIDERS


@dataclass(frozen=True)
class WheelGeometry:
    """Wheel radius ``radius`` [m], track width ``track`` [m] (distance between the wheel
    centres), and the wheel speed limits [rad/s] of the left and right actuators."""

    radius: float
    track: float
    left_range: tuple[float, float]
    right_range: tuple[float, float]

    def __post_init__(self):
        if self.radius <= 0 or self.track <= 0:
            raise ValueError(f"wheel radius and track must be > 0, got {self.radius}, "
                             f"{self.track}")
        for lo, hi in (self.left_range, self.right_range):
            if not lo < 0.0 < hi:
                raise ValueError(f"wheel speed range must contain 0 inside, got {(lo, hi)}")

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> WheelGeometry:
        """Read the geometry from a compiled model of ``models/diffdrive.xml``: the radius of
        the wheel colliders, the distance between the wheel bodies, the motors' ctrlrange."""
        radii = [float(model.geom(g).size[0]) for g in WHEEL_COLLIDERS]
        if abs(radii[0] - radii[1]) > 1e-12:
            raise ValueError(f"left and right wheel radii differ: {radii}")
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        left, right = (data.xpos[model.body(b).id] for b in WHEEL_BODIES)
        ranges = []
        for name in MOTORS:
            act = model.actuator(name)
            if not model.actuator_ctrllimited[act.id]:
                raise ValueError(f"actuator {name} has no ctrlrange")
            ranges.append(tuple(float(x) for x in act.ctrlrange))
        return cls(radius=radii[0], track=float(np.linalg.norm(left - right)),
                   left_range=ranges[0], right_range=ranges[1])

    def wheel_speeds(self, v, w) -> np.ndarray:
        """Unsaturated wheel speeds ``[..., (ω_left, ω_right)]`` [rad/s] for twist (v, ω)."""
        v, w = np.asarray(v, dtype=float), np.asarray(w, dtype=float)
        half = 0.5 * self.track * w
        return np.stack(np.broadcast_arrays((v - half) / self.radius,
                                            (v + half) / self.radius), axis=-1)

    def saturate(self, speeds) -> np.ndarray:
        """Scale each pair of wheel speeds by one factor in (0, 1] so that both lie in their
        actuator's range: the ratio of the two, hence the curvature, is kept."""
        s = np.asarray(speeds, dtype=float)
        lo = np.array([self.left_range[0], self.right_range[0]])
        hi = np.array([self.left_range[1], self.right_range[1]])
        with np.errstate(divide="ignore", invalid="ignore"):
            factor = np.where(s > hi, hi / s, np.where(s < lo, lo / s, 1.0))
        return s * factor.min(axis=-1, keepdims=True)

    def command(self, v, w) -> np.ndarray:
        """The actuator command: wheel speeds for (v, ω), saturated to the ctrlrange."""
        return self.saturate(self.wheel_speeds(v, w))

    def body_twist(self, speeds) -> np.ndarray:
        """The inverse map, for diagnostics: ``[..., (v, ω)]`` from wheel speeds [rad/s]."""
        s = np.asarray(speeds, dtype=float)
        left, right = s[..., 0], s[..., 1]
        return np.stack([self.radius * (right + left) / 2.0,
                         self.radius * (right - left) / self.track], axis=-1)
