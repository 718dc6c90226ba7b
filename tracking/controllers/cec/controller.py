"""The CEC controller: one step is the NLP solved by the solve policy, then the recovery
heuristics, then the command (see :mod:`tracking.controllers.cec` for the whole)."""

from __future__ import annotations

from typing import Any

import numpy as np

from tracking.controllers.base import Controller
from tracking.controllers.cec.options import CecOptions
from tracking.controllers.cec.recovery import Recovery
from tracking.controllers.cec.solve import SolvePolicy, build_solvers
from tracking.plants.prediction import PlantModel
from tracking.problem.dynamics import error_state, wrap_angle
from tracking.problem.scenario import Scenario


class CecController(Controller):
    """Receding-horizon CEC; see :mod:`tracking.controllers.cec` for the problem and the
    solvers. ``problem`` is the NLP (:class:`CecProblem`), ``solving`` the run's solve
    policy (:class:`SolvePolicy`: warm start, counts), ``recovery`` its heuristics
    (:class:`Recovery`). The previous command is the loop's ``u_prev``."""

    name = "cec"
    avoids_obstacles = True
    Options = CecOptions

    def reset(self, scenario: Scenario, model: PlantModel | None = None) -> None:
        super().reset(scenario, model)
        self.solvers = build_solvers(scenario, self.options, self.model)
        self.problem = self.solvers.problem
        if self.options.rescue:  # built here, not inside the first step that needs it
            _ = self.solvers.rescue_solver
        T = self.options.horizon
        # The reference over the whole run and a horizon beyond, headings unwrapped once;
        # a window is a slice of it moved to the branch of its first (wrapped) heading.
        self._refs = scenario.reference.sample(np.arange(scenario.steps + T + 1))
        self._refs[:, 2] = np.unwrap(self._refs[:, 2])
        self.solving = SolvePolicy(self.solvers, scenario, self.model)
        self.recovery = Recovery(self.solving)
        self._plan: np.ndarray | None = None

    def window(self, k: int) -> np.ndarray:
        """Reference poses r_k..r_{k+T} (T+1, 3), the first heading wrapped, the rest
        unwrapped from it (equal to ``reference.window(k, T+1)``)."""
        T = self.options.horizon
        if k + T + 1 > len(self._refs):
            return self.scenario.reference.window(k, T + 1)
        ref = self._refs[k:k + T + 1].copy()
        ref[:, 2] -= ref[0, 2] - wrap_angle(ref[0, 2])
        return ref

    def act(self, k: int, state: np.ndarray) -> np.ndarray:
        ref = self.window(k)
        e0 = error_state(state, ref[0])
        if not np.all(np.isfinite(e0)):
            return self._fallback(ref, None)
        u_prev = self.u_prev
        p = np.concatenate([e0, ref.ravel(), u_prev])
        result = self.solving.solve(e0, ref, p, u_prev)
        if result is None:
            return self._fallback(ref, e0[2])
        rec = self.recovery
        result = rec.unpark(result, e0, ref, state, p, u_prev)
        result, hits = rec.veto(result, e0, ref, state, p, u_prev)
        self.solving.keep(result, ref)
        w = result[0]
        self._plan = self.problem.positions(w, ref, e0)
        u = rec.stop_and_turn(state, w[:2], u_prev) if hits else w[:2]
        return self._command(u)

    def _command(self, u: np.ndarray) -> np.ndarray:
        """The command returned, clipped to the box (a copy)."""
        return np.clip(u, self.scenario.robot.u_min, self.scenario.robot.u_max)

    def _fallback(self, ref: np.ndarray, e0_heading: float | None) -> np.ndarray:
        """A failed call: the previous plan shifted by one step, or a stop without one."""
        self.solver_failures += 1
        u, self._plan = self.solving.fallback(ref, e0_heading, self.u_prev)
        return self._command(u)

    def plan(self) -> np.ndarray | None:
        """Predicted positions p_0..p_T (T+1, 2) of the last solve, or of the previous plan
        shifted by one step after a failure; None before any plan exists."""
        return self._plan

    def info(self) -> dict[str, Any]:
        return {"solver": self.solvers.solver_name, "hessian": self.solvers.hessian,
                "compiled": self.solvers.compiled,
                "horizon": self.options.horizon,
                "margin": self.options.margin, "model": self.model.describe(),
                "path_points": self.problem.path_points,
                **self.solving.info(), **self.recovery.info()}
