"""The report's CEC, as the report built it: a CasADi ``Opti`` problem rebuilt and solved
with IPOPT from scratch at every step. Kept as the benchmark reference for
``tracking bench cec`` (the project's controller is :mod:`tracking.controllers.cec`)."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from tracking.controllers.base import Controller
from tracking.core.errors import OptionError
from tracking.problem.dynamics import error_state, error_step, stage_cost, terminal_cost


@dataclass(frozen=True)
class NaiveCecOptions:
    horizon: int = 10  # T, control steps predicted

    def __post_init__(self):
        if self.horizon < 1:
            raise OptionError("horizon", f"must be >= 1, got {self.horizon}")


class NaiveCecController(Controller):
    """Section III of the report: variables U (2×T) and E (3×(T+1)), E₀ = the current
    error (heading wrapped), e_{t+1} = g(t, e_t, u_t, 0), u ∈ U, positions p_0..p_{T-1}
    in the arena and outside every obstacle (hard, squared distances), discounted stage
    cost for t = 0..T-1 plus the terminal cost; a fresh ``Opti`` and IPOPT (zero initial
    guess) every call. On a failed solve it applies the solver's last iterate, clipped
    (the report had no fallback) and counts it."""

    name = "cec-report"
    avoids_obstacles = True
    Options = NaiveCecOptions

    def reset(self, scenario, model=None) -> None:
        # The report's method plans with the report's Euler step on any plant.
        super().reset(scenario)
        self._plan: np.ndarray | None = None

    def act(self, k: int, state: np.ndarray) -> np.ndarray:
        sc = self.scenario
        T = self.options.horizon
        ref = sc.reference.window(k, T + 1)
        e0 = error_state(state, ref[0])
        c = sc.cost

        opti = ca.Opti()
        U = opti.variable(2, T)
        E = opti.variable(3, T + 1)
        opti.subject_to(E[:, 0] == e0)
        cost = 0
        xmin, xmax, ymin, ymax = sc.arena.bounds
        for t in range(T):
            r_t, r_n = ca.DM(ref[t]), ca.DM(ref[t + 1])
            opti.subject_to(E[:, t + 1] == error_step(E[:, t], U[:, t], r_t, r_n, sc.dt))
            cost += c.gamma**t * stage_cost(E[:, t], U[:, t], c.Q_matrix, c.q, c.R_matrix,
                                          c.heading)
            opti.subject_to(opti.bounded(sc.robot.u_min[0], U[0, t], sc.robot.u_max[0]))
            opti.subject_to(opti.bounded(sc.robot.u_min[1], U[1, t], sc.robot.u_max[1]))
            x = E[0, t] + ref[t, 0]  # the report constrains the positions at t = 0..T-1
            y = E[1, t] + ref[t, 1]
            opti.subject_to(opti.bounded(xmin, x, xmax))
            opti.subject_to(opti.bounded(ymin, y, ymax))
            for cx, cy, r in sc.arena.obstacles:
                opti.subject_to((x - cx) ** 2 + (y - cy) ** 2 > (r + sc.robot.radius) ** 2)
        cost += terminal_cost(E[:, T], c.Q_matrix, c.q, c.heading)
        opti.minimize(cost)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
        try:
            sol = opti.solve()
            u = np.array(sol.value(U[:, 0])).reshape(2)
            e = np.array(sol.value(E))
        except RuntimeError:  # the report had no fallback: count it, use the last iterate
            self.solver_failures += 1
            u = np.array(opti.debug.value(U[:, 0])).reshape(2)
            e = np.array(opti.debug.value(E))
        if not np.all(np.isfinite(u)):
            u = np.zeros(2)
        self._plan = (e[:2, :] + ref[:, :2].T).T
        return np.clip(u, sc.robot.u_min, sc.robot.u_max)

    def plan(self) -> np.ndarray | None:
        return self._plan
