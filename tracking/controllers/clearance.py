"""The obstacle-distance policy: every clearance that CEC, GPI and the safety filter keep
from obstacles and walls, derived in one place (:class:`ClearancePolicy`).

The user-facing settings stay where they are documented (``cec.margin``,
``cec.chance_eps``, ``cec.chance_stages``, ``cec.escape_margin``, ``safety.margin``,
``gpi.margin``; their defaults live in each Options class); this module gives each of
them its one meaning and computes every distance derived from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

from tracking.problem.scenario import Scenario

# safety.margin=-1 for a controller blind to obstacles: on the default scenario, seeds
# 0-19, the baseline with the filter touched in 4 of 20 MuJoCo runs at 0, 1 at 0.05, none
# at 0.1 (kinematic: 0, 1, 0); CEC, which keeps its own margin, tracked 40 % worse at 0.1.
BLIND_MARGIN = 0.1


@dataclass(frozen=True)
class ClearancePolicy:
    """How far from obstacles and walls the robot is kept, for one scenario and one set of
    settings. Every distance is a clearance [m]; ``*_pad`` ones are measured from the
    robot's centre (they include the footprint ``radius``), the others from the footprint.

    * ``radius``: the footprint (``robot.radius``); a clearance of 0 is contact.
    * ``sigma``: the scenario's position noise σ (the larger of x and y) [m per period].
    * ``margin`` (``cec.margin``): CEC's planning margin. Every constrained stage of CEC's
      plan keeps this much from every obstacle and wall, give or take its slack; it covers
      one period's noise (0.15 m ≈ 3.7σ on the default scenario).
    * ``chance_eps`` ε, ``chance_stages`` S (``cec.chance_*``): the chance-constraint
      tightening. Stage t of the plan keeps :meth:`tightening` (t) = z·σ·(√min(t, S) − 1)
      more, z the normal quantile of 1 − ε: nothing at stage 1 (the margin covers one
      period), the open-loop spread of up to S periods later (the next solves correct the
      rest). ε = 0: off. :meth:`stage_pad` (t) is the whole of it, footprint included.
    * ``escape_margin`` (``cec.escape_margin``): the escape band, beyond the margin. A CEC
      plan that stands still within ``margin`` + this band counts as parked and is offered
      escape guesses (:meth:`parked_pad`); -1: the tightening's largest over the plan's
      stages (a plan waiting there violates its later stages' margins).
    * ``filter_setting`` (``safety.margin``): the safety filter's clearance beyond its
      noise tube; -1 (:meth:`filter_margin`): ``BLIND_MARGIN`` for a controller blind to
      obstacles (the baseline), 0 for one that keeps its own margin (CEC, GPI); the kernel
      filter's is :meth:`kernel_margin`.
    * ``ramp`` (``gpi.margin``): GPI's collision penalty is full at contact and falls
      linearly to nothing at this clearance (:meth:`penalty_share`); 0: a step at contact.

    A setting not given to :meth:`from_options` keeps its neutral value here (no margin,
    no tightening, the filter's margin by controller).
    """

    radius: float = 0.0
    sigma: float = 0.0
    margin: float = 0.0
    chance_eps: float = 0.0
    chance_stages: int = 1
    escape_margin: float = -1.0
    filter_setting: float = -1.0
    ramp: float = 0.0

    @classmethod
    def from_options(cls, scenario: Scenario, *, cec: Any = None, safety: Any = None,
                     gpi: Any = None) -> ClearancePolicy:
        """The policy of ``scenario`` with the settings of any of ``CecOptions``,
        ``SafetyOptions`` and ``GPIOptions`` given."""
        values: dict[str, Any] = {"radius": scenario.robot.radius,
                                  "sigma": max(scenario.noise.sigma[:2])}
        if cec is not None:
            values.update(margin=cec.margin, chance_eps=cec.chance_eps,
                          chance_stages=cec.chance_stages, escape_margin=cec.escape_margin)
        if safety is not None:
            values["filter_setting"] = safety.margin
        if gpi is not None:
            values["ramp"] = gpi.margin
        return cls(**values)

    # ------------------------------------------------------------------ CEC
    def tightening(self, t: int) -> float:
        """The chance tightening at stage t [m]: z·σ·(√min(t, S) − 1), 0 when ε = 0."""
        if self.chance_eps <= 0:
            return 0.0
        z = NormalDist().inv_cdf(1.0 - self.chance_eps)
        return z * self.sigma * (np.sqrt(min(t, self.chance_stages)) - 1.0)

    @property
    def margin_pad(self) -> float:
        """Footprint plus margin: the clearance from the centre that CEC's margin keeps."""
        return self.radius + self.margin

    def stage_pad(self, t: int) -> float:
        """Footprint, margin and tightening: what CEC's stage t keeps from the centre."""
        return self.radius + self.margin + self.tightening(t)

    def escape_band(self, stages: Any) -> float:
        """The escape band beyond the margin for a plan constraining ``stages``."""
        if self.escape_margin >= 0:
            return self.escape_margin
        return max((self.tightening(t) for t in stages), default=0.0)

    def parked_pad(self, stages: Any) -> float:
        """Footprint, margin and escape band: within this a standstill counts as parked."""
        return self.radius + self.margin + self.escape_band(stages)

    # ------------------------------------------------------------------ the filter
    def filter_margin(self, avoids_obstacles: bool) -> float:
        """The safety filter's margin for a controller that avoids obstacles itself or not."""
        if self.filter_setting >= 0:
            return self.filter_setting
        return 0.0 if avoids_obstacles else BLIND_MARGIN

    def kernel_margin(self) -> float:
        """The kernel filter's margin (``safety.method = kernel``): its disturbance box
        (±kσ and the model's one-step error) stands for the sampled filter's noise tube and
        for ``BLIND_MARGIN`` alike, so -1 means none beyond the footprint; a margin set
        (>= 0) is kept as given."""
        return self.filter_setting if self.filter_setting >= 0 else 0.0

    # ------------------------------------------------------------------ GPI
    def penalty_share(self, clear: np.ndarray) -> np.ndarray:
        """The share of GPI's collision penalty at footprint clearances ``clear``: 1 at 0
        and below, falling linearly to 0 at ``ramp`` (a step at contact when 0)."""
        if self.ramp > 0:
            return np.clip((self.ramp - clear) / self.ramp, 0.0, 1.0)
        return (clear < 0).astype(float)


__all__ = ["BLIND_MARGIN", "ClearancePolicy"]
