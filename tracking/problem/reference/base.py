"""The reference interface: a time-parameterised pose ``(r_t, α_t)`` sampled at steps."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, fields
from fractions import Fraction
from typing import Any, ClassVar

import numpy as np

from tracking.problem.dynamics import wrap_angle

# The largest angle [rad] a scenario may give: a float holds it to 1.2e-10 rad (its ulp);
# at 1e16 rad the ulp is a whole turn, and wrapping such an angle means nothing.
MAX_ANGLE = 1e6


@dataclass(frozen=True)
class Reference(ABC):
    """A reference trajectory. Subclasses are frozen dataclasses whose fields (all but
    ``dt``) are the keys of the scenario's ``[reference]`` table for their kind."""

    kind: ClassVar[str]
    angle_keys: ClassVar[tuple[str, ...]] = ()  # keys in rad, checked against MAX_ANGLE
    dt: float = field(default=0.5, kw_only=True)

    @abstractmethod
    def at(self, t: np.ndarray) -> np.ndarray:
        """Poses ``(x, y, α)`` at times ``t`` [s]; shape ``t.shape + (3,)``, α wrapped."""

    @property
    @abstractmethod
    def period_s(self) -> float | None:
        """The period in seconds, or None when the reference does not repeat."""

    def sample(self, k: Any) -> np.ndarray:
        """Poses at step indices ``k`` (array-like), shape ``(N, 3)`` for a 1-D ``k``."""
        return self.at(np.asarray(k, dtype=float) * self.dt)

    def window(self, k0: int, n: int) -> np.ndarray:
        """``n`` poses from step ``k0`` on, headings unwrapped along the window (the first
        one wrapped), as a receding-horizon controller wants them."""
        s = self.sample(np.arange(k0, k0 + n))
        s[:, 2] = np.unwrap(s[:, 2])
        return s

    @abstractmethod
    def speed_floor(self) -> tuple[float, str]:
        """A lower bound on the reference's top speed [m/s] (its exact top speed where it
        is known), and the key of its ``[reference]`` table that sets it."""

    def turn_rate(self) -> tuple[float, str] | None:
        """The rate [rad/s] at which the reference's phase turns, and the key that sets it;
        None for a reference without one."""
        return None

    @property
    def period_steps(self) -> int | None:
        """The period as a whole number of control steps, or None (not periodic, or the
        period is not a multiple of ``dt``)."""
        p = self.period_s
        if p is None:
            return None
        steps = p / self.dt
        return int(round(steps)) if abs(steps - round(steps)) < 1e-6 and steps >= 1 else None

    def params(self) -> dict[str, Any]:
        """The ``[reference]`` table that describes this reference."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in fields(self):
            if f.name != "dt" and f.repr:
                v = getattr(self, f.name)
                out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


def common_period(*angular_rates: float) -> float | None:
    """The smallest T > 0 with every ``rate·T`` a multiple of 2π, or None when the rates
    are not in a rational ratio (with denominators up to 1000)."""
    rates = [abs(r) for r in angular_rates if r != 0.0]
    if not rates:
        return None
    base = rates[0]
    denom = 1
    for r in rates[1:]:
        ratio = Fraction(r / base).limit_denominator(1000)
        if abs(float(ratio) - r / base) > 1e-9:
            return None
        denom = math.lcm(denom, ratio.denominator)
    return 2.0 * math.pi * denom / base


def heading_from_velocity(vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
    return wrap_angle(np.arctan2(vy, vx))
