"""CEC's solve policy: which solver solves a step, how it is started, and what happens
when it fails.

:class:`SolvePolicy` is one run's use of the solvers of :mod:`.solvers`: the warm start
from the previous solution shifted by one step (FATROP's full solve in place of the
real-time iteration near obstacles, where ``rti_full_near`` is on), the status check of
every call, the retry from a cold start, the IPOPT rescue, and the fallback to the
previous plan shifted (a stop when there is none).
"""

from __future__ import annotations

import numpy as np

from tracking.controllers.cec.solvers import CecSolvers
from tracking.plants.prediction import PlantModel
from tracking.problem.scenario import Scenario

# Solver statuses after which an iterate is usable if it is feasible (an early stop).
_EARLY_STOPS = {"Maximum_Iterations_Exceeded", "Search_Direction_Becomes_Too_Small",
                "Solved_To_Acceptable_Level"}

Result = tuple[np.ndarray, np.ndarray, np.ndarray]  # (w, lam_x, lam_g)


class SolvePolicy:
    """One run's solves: warm start, status checks, retry, rescue and fallback, with
    their counts (``iterations``, ``statuses``, ``inexact_solves``, ``retries``,
    ``rescues``, ``fallback_stops``). ``w``, ``lam_x``, ``lam_g`` and ``ref`` hold the
    last solution (or shifted plan) and the reference window it belongs to."""

    def __init__(self, solvers: CecSolvers, scenario: Scenario, model: PlantModel):
        self.solvers, self.problem = solvers, solvers.problem
        self.scenario, self.model = scenario, model
        self.options = self.problem.options
        self.w: np.ndarray | None = None
        self.lam_x = np.zeros(self.problem.nw)
        self.lam_g = np.zeros(self.problem.ng)
        self.ref: np.ndarray | None = None
        self.iterations: list[int] = []
        self.statuses: dict[str, int] = {}  # solver return status -> calls
        self.inexact_solves = 0
        self.retries = 0
        self.rescues = 0
        self.fallback_stops = 0
        self.rti_fallbacks = 0  # real-time iterations finished by FATROP's full solve
        self.full_steps = 0  # steps solved by FATROP in place of the iteration (rti_near)
        self._near_pad = (scenario.robot.radius + max(self.options.margin, 0.0)
                          + float(np.max(self.problem.band_max, initial=0.0))
                          + self.options.rti_near)

    def zeros(self) -> tuple[np.ndarray, np.ndarray]:
        """Multipliers of a cold start."""
        return np.zeros(self.problem.nw), np.zeros(self.problem.ng)

    def guess(self, e0: np.ndarray, ref: np.ndarray, p: np.ndarray, u_prev: np.ndarray,
              U: np.ndarray | None = None) -> np.ndarray:
        """A guess that needs no history: the robot standing still (v = 0, ω = 0, or the
        nearest allowed values) with the least slacks that satisfy every constraint for
        the parameters ``p`` (the swept path's and the tightened margins included), so a
        feasible plan of the NLP. Unlike a guess on the reference (which runs 0.3 m inside
        C1), it starts the solver outside the obstacles, away from plans that cut through
        them. ``U`` (T, 2): other controls; ``u_prev`` the command applied last."""
        pb, sc = self.problem, self.scenario
        if U is None:
            U = np.tile(np.clip(np.zeros(2), sc.robot.u_min, sc.robot.u_max), (pb.T, 1))
        poses = [e0 + ref[0]]
        prev = u_prev
        for t in range(pb.T):
            poses.append(self.model.step(poses[-1], U[t], prev, sc.dt))
            prev = U[t]
        poses = np.array(poses)
        w = np.concatenate([U.ravel(), (poses[1:] - ref[1:]).ravel(),
                            np.zeros(pb.ns + pb.nb)])
        return pb.with_feasible_slacks(w, p)

    def shifted(self, ref: np.ndarray, e0_heading: float | None,
                u_prev: np.ndarray) -> Result:
        """The last solution moved one step on: primal (the final control repeated and
        the final state propagated with the plant's model), multipliers stage by stage."""
        pb = self.problem
        U, _, s = pb.split(self.w)
        poses = self._plan_poses()  # at old stages 1..T = new stages 0..T-1, and one more
        last_prev = U[-2] if len(U) > 1 else u_prev
        poses = np.vstack([poses, self.model.step(poses[-1], U[-1], last_prev,
                                                  self.scenario.dt)])
        E_new = poses[1:] - ref[1:]
        if e0_heading is not None:  # stay on the 2π branch of the measured heading error
            E_new[:, 2] += 2 * np.pi * np.round((e0_heading - (poses[0, 2] - ref[0, 2]))
                                                / (2 * np.pi))
        band = np.minimum(_shift(pb.band(self.w)), pb.band_max)  # a stage's own bound
        w = np.concatenate([_shift(U).ravel(), E_new.ravel(), _shift(s), band])
        lu, le, ls = pb.split(self.lam_x)
        lam_x = np.concatenate([_shift(lu).ravel(), le.ravel(), _shift(ls),
                                _shift(pb.band(self.lam_x))])
        dyn = self.lam_g[:pb.n_dyn].reshape(pb.T, 3)
        cons = self.lam_g[pb.n_dyn:].reshape(-1, pb.n_per_stage)
        lam_g = np.concatenate([_shift(dyn).ravel(), _shift(cons).ravel()])
        return w, lam_x, lam_g

    def shifted_controls(self) -> np.ndarray:
        """The last solution's controls, slacks and band moved one step on (the final
        ones repeated), its errors left as they were: the start of a solver that rolls the
        errors out from the controls itself (``rti``)."""
        pb, w = self.problem, self.w
        i = pb.nu + pb.ne
        return np.concatenate([w[2:pb.nu], w[pb.nu - 2:pb.nu], w[pb.nu:i],
                               _shift(w[i:i + pb.ns]), _shift(pb.band(w))])

    def attempt(self, w0, lam_x0, lam_g0, *, p, rescue: bool = False,
                cold: bool = False, full: bool = False) -> Result | None:
        """One solver call with its status checked: (w, lam_x, lam_g), or None when it
        failed (an error, a non-finite result, or an early stop that is not feasible)."""
        pb, solvers = self.problem, self.solvers
        try:
            w, g, lam_x, lam_g = solvers.call(w0, p, lam_x0, lam_g0, rescue, cold, full)
        except RuntimeError:  # an evaluation error inside the solver
            return None
        stats = solvers.stats()
        self.iterations.append(int(stats.get("iter_count", 0)))
        status = str(stats.get("return_status", "unknown"))
        self.statuses[status] = self.statuses.get(status, 0) + 1
        if not np.all(np.isfinite(w)):
            return None
        if not stats.get("success", False):
            # the real-time iteration's rows hold by construction: its bounds are checked
            violation = stats["violation"] if "violation" in stats else pb.violation(w, g)
            if not (status in _EARLY_STOPS and violation <= self.options.feasibility_tol):
                return None
            self.inexact_solves += 1
        return w, lam_x, lam_g

    def cold_rescue(self, e0, ref, p, u_prev) -> Result | None:
        """IPOPT from the standstill guess (:meth:`guess`)."""
        return self.attempt(self.guess(e0, ref, p, u_prev), *self.zeros(), p=p, rescue=True)

    def solve(self, e0: np.ndarray, ref: np.ndarray, p: np.ndarray,
              u_prev: np.ndarray) -> Result | None:
        """This step's solution: warm, retried cold, then rescued; None when all failed."""
        options = self.options
        warm = self.w is not None and options.warm_start
        if warm:
            start, rti, full = None, self.solvers.rti, False
            if rti is not None and not self._near(e0, ref):  # it reads controls and slacks
                result = self.attempt(self.shifted_controls(), None, None, p=p)
                if (result is not None and 0 < options.rti_fallback < rti.moved):
                    # not converged where it matters: FATROP's full solve from its iterate
                    self.rti_fallbacks += 1
                    finished = self.attempt(result[0], *self.zeros(), p=p, cold=True)
                    result = finished if finished is not None else result
            else:  # (near an obstacle, FATROP's full solve in place of the iteration)
                full = rti is not None
                self.full_steps += int(full)
                start = self.shifted(ref, e0[2], u_prev)
                result = self.attempt(*start, p=p, full=full)
            if result is None and self.solvers.stagewise is not None and not full:
                # FATROP: the same start again with its default barrier parameter (the
                # small one suits a start near the solution only), or after a failed
                # real-time iteration FATROP's full solve from it.
                self.retries += 1
                if start is None:
                    start = self.shifted(ref, e0[2], u_prev)
                result = self.attempt(*start, p=p, cold=True)
            if result is None:
                # The warm start led the solver astray (seen when noise moves the robot
                # into the margin): a retry from a cold start.
                self.retries += 1
                result = self.attempt(self.guess(e0, ref, p, u_prev), *self.zeros(), p=p,
                                      cold=True)
        elif options.warm_start and options.rescue:
            result = None  # the first call: IPOPT below handles a cold start best
        else:
            result = self.attempt(self.guess(e0, ref, p, u_prev), *self.zeros(), p=p,
                                  cold=True)
        if result is None and options.rescue:
            self.rescues += int(warm)
            result = self.cold_rescue(e0, ref, p, u_prev)
        return result

    def _near(self, e0: np.ndarray, ref: np.ndarray) -> bool:
        """Whether the robot or the last plan's positions come within ``rti_near`` of an
        obstacle's or wall's clearance (never where ``rti_full_near`` is off)."""
        if self.options.rti_full_near != "on" or self.w is None:
            return False
        pts = np.vstack([e0[:2] + ref[0, :2], self._plan_poses()[:, :2]])
        return bool(np.min(self.scenario.arena.clearance(pts, self._near_pad)) < 0.0)

    def _plan_poses(self) -> np.ndarray:
        """The last plan's predicted poses (T, 3), stages 1..T."""
        return self.problem.split(self.w)[1] + self.ref[1:]

    def keep(self, result: Result, ref: np.ndarray) -> None:
        """Remember the step's solution for the next warm start."""
        (self.w, self.lam_x, self.lam_g), self.ref = result, ref

    def fallback(self, ref: np.ndarray, e0_heading: float | None,
                 u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """A failed call: the previous plan shifted by one step, or a stop without one;
        (the command, the plan's positions)."""
        if self.w is None:
            self.fallback_stops += 1
            return np.zeros(2), None
        start = self._plan_poses()[0, :2]  # where the old plan put the robot now
        self.keep(self.shifted(ref, e0_heading, u_prev), ref)
        U, E, _ = self.problem.split(self.w)
        u = U[0] if np.all(np.isfinite(U[0])) else np.zeros(2)
        return u, np.vstack([start, E[:, :2] + ref[1:, :2]])

    def info(self) -> dict:
        """The figures of the run's solves, for the result file."""
        its = np.asarray(self.iterations or [0])
        return {"iterations": {"mean": float(its.mean()), "median": float(np.median(its)),
                               "max": int(its.max())},
                "statuses": dict(self.statuses), "inexact_solves": self.inexact_solves,
                "retries": self.retries, "rescues": self.rescues,
                "fallback_stops": self.fallback_stops, "rti_fallbacks": self.rti_fallbacks,
                "full_steps": self.full_steps}


def _shift(a: np.ndarray) -> np.ndarray:
    """Rows (or entries) of ``a`` moved one place forward, the last one repeated."""
    if a.size == 0:
        return a
    return np.concatenate([a[1:], a[-1:]])
