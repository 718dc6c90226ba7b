"""Pure pursuit: steer on the arc through a look-ahead point of the reference."""

from dataclasses import dataclass

import numpy as np

from tracking.controllers import Controller
from tracking.core.errors import OptionError
from tracking.problem.dynamics import wrap_angle


@dataclass(frozen=True)
class PurePursuitOptions:
    lookahead: int = 2  # the look-ahead point: the reference this many steps ahead
    k_v: float = 1.0  # speed: k_v x (distance to the point) / (look-ahead time)

    def __post_init__(self):
        if self.lookahead < 1:
            raise OptionError("lookahead", f"must be >= 1, got {self.lookahead}")
        if self.k_v <= 0:
            raise OptionError("k_v", f"must be > 0, got {self.k_v}")


class PurePursuit(Controller):
    """v reaches the look-ahead point in the look-ahead time; ω = v·κ with the curvature
    κ = 2 sin(α) / d of the arc to it (α: its bearing, d: its distance). A point behind
    the robot: turn on the spot. v and ω are kept in the scenario's box, v slowed when ω
    saturates so the arc is kept."""

    name = "pure_pursuit"
    Options = PurePursuitOptions

    def act(self, k: int, state: np.ndarray) -> np.ndarray:
        sc, o = self.scenario, self.options
        lo, hi = sc.robot.u_min, sc.robot.u_max
        point = sc.reference.sample([k + o.lookahead])[0]
        dx, dy = point[0] - state[0], point[1] - state[1]
        d = max(float(np.hypot(dx, dy)), 1e-9)
        alpha = wrap_angle(np.arctan2(dy, dx) - state[2])
        if np.cos(alpha) <= 0.0:  # behind: turn towards it on the spot
            return np.clip([0.0, hi[1] * np.sign(alpha)], lo, hi)
        v = min(o.k_v * d / (o.lookahead * sc.dt), hi[0])
        kappa = 2.0 * np.sin(alpha) / d
        if abs(v * kappa) > hi[1]:  # too sharp: slow down, keep the arc
            v = hi[1] / abs(kappa)
        return np.clip([v, v * kappa], lo, hi)
