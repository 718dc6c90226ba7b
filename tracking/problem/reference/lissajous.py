"""The course's Lissajous reference (the report's problem)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tracking.problem.reference.base import Reference, common_period, heading_from_velocity


@dataclass(frozen=True)
class Lissajous(Reference):
    """r(t) = center + (A·sin(a·t + δ), B·sin(b·t)), α(t) the heading of ṙ(t)."""

    kind = "lissajous"
    angle_keys = ("delta",)
    A: float = 2.0
    B: float = 2.0
    a: float = 2.0 * math.pi / 50.0  # rad/s
    b: float = 3.0 * 2.0 * math.pi / 50.0  # rad/s
    delta: float = math.pi / 2.0
    center: tuple[float, float] = (0.0, 0.0)

    def at(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        x = self.center[0] + self.A * np.sin(self.a * t + self.delta)
        y = self.center[1] + self.B * np.sin(self.b * t)
        heading = heading_from_velocity(
            self.A * self.a * np.cos(self.a * t + self.delta), self.B * self.b * np.cos(self.b * t)
        )
        return np.stack([x, y, heading], axis=-1)

    @property
    def period_s(self) -> float | None:
        return common_period(self.a, self.b)

    def speed_floor(self) -> tuple[float, str]:
        """The larger of |A·a| and |B·b|: the speed where x crosses the centre is at least
        |A·a|, where y does at least |B·b| (the top speed is at most the root of the sum of
        their squares)."""
        return max((abs(self.A * self.a), "a"), (abs(self.B * self.b), "b"))

    def turn_rate(self) -> tuple[float, str] | None:
        """The larger angular frequency, |a| or |b|."""
        return max((abs(self.a), "a"), (abs(self.b), "b"))
