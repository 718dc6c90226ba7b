"""A circle driven at constant speed."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tracking.problem.dynamics import wrap_angle
from tracking.problem.reference.base import Reference


@dataclass(frozen=True)
class Circle(Reference):
    """r(t) = center + radius·(cos φ(t), sin φ(t)), φ(t) = phase + speed·t / radius.
    ``speed`` in m/s, negative for clockwise; α(t) is the tangent heading."""

    kind = "circle"
    angle_keys = ("phase",)
    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 1.5
    speed: float = math.pi / 10.0  # one lap of the default circle in 30 s (60 steps)
    phase: float = 0.0

    def at(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        phi = self.phase + self.speed * t / self.radius
        x = self.center[0] + self.radius * np.cos(phi)
        y = self.center[1] + self.radius * np.sin(phi)
        heading = wrap_angle(phi + math.copysign(math.pi / 2.0, self.speed))
        return np.stack([x, y, heading], axis=-1)

    @property
    def period_s(self) -> float | None:
        return None if self.speed == 0.0 else 2.0 * math.pi * self.radius / abs(self.speed)

    def speed_floor(self) -> tuple[float, str]:
        return abs(self.speed), "speed"

    def turn_rate(self) -> tuple[float, str] | None:
        """φ' = |speed| / radius: the tangent heading turns at that rate."""
        return abs(self.speed) / self.radius, "radius"
