"""The course's proportional baseline controller."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.controllers.base import Controller
from tracking.core.errors import OptionError
from tracking.problem.dynamics import wrap_angle


@dataclass(frozen=True)
class BaselineOptions:
    k_v: float = 0.55  # linear speed per metre of position error [1/s]
    k_w: float = 1.0  # yaw rate per radian of heading error [1/s]

    def __post_init__(self):
        if self.k_v < 0:
            raise OptionError("k_v", f"must be >= 0, got {self.k_v}")
        if self.k_w < 0:
            raise OptionError("k_w", f"must be >= 0, got {self.k_w}")


class BaselineController(Controller):
    """v = k_v·‖r - p‖, ω = k_w·wrap(α - θ), each clipped to its range. It knows no
    obstacles: the reference's own clearance is all it gets."""

    name = "baseline"
    Options = BaselineOptions

    def act(self, k: int, state: np.ndarray) -> np.ndarray:
        sc = self.scenario
        ref = sc.reference.sample([k])[0]
        v = self.options.k_v * np.hypot(state[0] - ref[0], state[1] - ref[1])
        w = self.options.k_w * wrap_angle(ref[2] - state[2])
        return np.clip(np.array([v, w]), sc.robot.u_min, sc.robot.u_max)
