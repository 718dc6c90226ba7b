"""CEC's solve policy: which solver, how it is started, and what happens when it fails.

:class:`CecSolvers` chooses and compiles the solvers of one :class:`CecProblem` (built once
per scenario, options and model: :func:`build_solvers`). :class:`SolvePolicy` is one run's
use of them: the warm start from the previous solution shifted by one step, the status
check of every call, the retry from a cold start, the IPOPT rescue, and the fallback to
the previous plan shifted (a stop when there is none).
"""

from __future__ import annotations

import dataclasses
import time

import casadi as ca
import numpy as np

from tracking.controllers.cec import compiled
from tracking.controllers.cec.cost_to_go import value_table_for
from tracking.controllers.cec.options import CecOptions, auto_solver
from tracking.controllers.cec.problem import CecProblem
from tracking.controllers.cec.rti import RealTimeIteration
from tracking.controllers.cec.stagewise import (
    FATROP_COLD_ITER,
    FATROP_MAX_ITER,
    FATROP_TOL,
    FATROP_WARM,
    FATROP_WARM_MU,
    StagewiseNlp,
)
from tracking.plants.prediction import EulerModel, PlantModel
from tracking.problem.scenario import Scenario

# Dual tolerance of SQP with the Gauss-Newton Hessian, whose dual residual converges
# linearly: 3e-3 tracks as well as 1e-4 (measured in MuJoCo, 3 seeds) at 1.4 ms a step.
GN_DUAL_TOL = 3e-3
RESCUE_MAX_ITER = 500  # iterations of the cold IPOPT rescue (at least; or max_iter)
# Active-set iterations per QP: a QP that cycles past this is a failed SQP step (retried),
# not a 0.5 s stall (seen at 1000, the qrqp default).
QP_MAX_ITER = 100
# Solver statuses after which an iterate is usable if it is feasible (an early stop).
_EARLY_STOPS = {"Maximum_Iterations_Exceeded", "Search_Direction_Becomes_Too_Small",
                "Solved_To_Acceptable_Level"}


class CecSolvers:
    """The solvers of one problem: the primary one (``solver_name``, ``hessian``) and the
    cold IPOPT rescue, built on first use; on compiled NLP functions where ``codegen``
    allows (:mod:`.compiled`: ``compiled`` says which, ``build_s`` the time it took)."""

    def __init__(self, problem: CecProblem):
        self.problem = pb = problem
        options = pb.options
        self.libraries: dict[str, str | None] = {}  # plugin -> its compiled library
        self.build_s = 0.0
        self._gn_hessian: ca.Function | None = None
        if options.hessian == "gauss-newton" and options.solver != "rti":  # rti: its own
            lf, lg = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", pb.ng)
            hess = lf * ca.hessian(pb.f, pb.w)[0]
            self._gn_hessian = ca.Function("cec_gn", [pb.w, pb.p, lf, lg], [ca.triu(hess)])
            self._gn_hessian_full = ca.Function("cec_gn_full", [pb.w, pb.p, lf, lg], [hess])
        self._lbx, self._ubx = ca.DM(pb.lbx), ca.DM(pb.ubx)
        self._lbg, self._ubg = ca.DM(pb.lbg), ca.DM(pb.ubg)
        self._rescue: ca.Function | None = None
        self.cold_solver: ca.Function | None = None  # the primary from a cold start
        self.solver_name = options.solver
        if options.solver == "auto":
            self.solver_name = auto_solver(options, pb.model)
        # Gauss-Newton (the cost's curvature alone) is cheaper per iteration on the RK4
        # model (5.1 against 9.6 ms a step with IPOPT in MuJoCo) but failed a step and
        # tracked worse on one seed in three (measured): the default stays exact.
        self.hessian = "exact" if self._gn_hessian is None else "gauss-newton"
        # FATROP solves the same NLP in its stage order (.stagewise), exact Hessian only.
        self.stagewise: StagewiseNlp | None = None
        self.rti: RealTimeIteration | None = None
        if self.solver_name in ("fatrop", "rti"):
            self.stagewise = st = StagewiseNlp(pb, pb.scenario)
            self._stage_bounds = [ca.DM(st.lbx), ca.DM(st.ubx), ca.DM(st.lbg), ca.DM(st.ubg)]
            self.cold_solver = self._fatrop(dataclasses.replace(
                options, max_iter=max(options.max_iter, FATROP_COLD_ITER)), warm=False)
            if self.solver_name == "rti":
                start = time.perf_counter()
                self.rti = RealTimeIteration(
                    pb, options.rti_iterations, options.rti_tol, options.rti_line_search,
                    compiled.enabled(options.codegen, "rti"), compiled.cache_dir())
                self.build_s += time.perf_counter() - start
                self.solver = self.cold_solver
                self.hessian = "gauss-newton"  # the iteration's (FATROP's fallback: exact)
            else:
                self.solver = self._fatrop(options, warm=options.warm_start)
        else:
            self.solver = (self._ipopt(options.warm_start, options.max_iter)
                           if self.solver_name == "ipopt" else self._sqp(options))
        self.last_solver = self.solver

    def _nlpsol(self, name: str, plugin: str, opts: dict,
                source: CecProblem | StagewiseNlp | None = None,
                codegen: bool = True) -> ca.Function:
        """The solver ``plugin`` on the NLP of ``source`` (the problem by default): on the
        cached compiled library (compiled first if missing; the scenario's numbers are its
        parameters) when codegen is on, a compiler is found and the Hessian is exact;
        else on the symbolic NLP with the scenario's numbers folded in."""
        start = time.perf_counter()
        source = self.problem if source is None else source
        lib = None
        if (codegen and self._gn_hessian is None
                and compiled.enabled(self.problem.options.codegen, plugin)):
            lib = compiled.library_path(source, plugin, self.hessian)
        if lib is not None and lib.exists():
            solver = ca.nlpsol(name, plugin, str(lib), opts)
        elif lib is not None:  # the scenario's numbers as parameters: a library per shape
            solver = ca.nlpsol(name, plugin, source.nlp, {**opts, "expand": True})
            if compiled.compile_library(solver, lib):
                solver = ca.nlpsol(name, plugin, str(lib), opts)
            else:
                lib = None
        if lib is None:
            solver = ca.nlpsol(name, plugin, self.problem.fixed(source.nlp),
                               {**opts, "expand": True})
        self.libraries[plugin] = None if lib is None else str(lib)
        self.build_s += time.perf_counter() - start
        return solver

    @property
    def compiled(self) -> bool:
        """Whether the primary solver runs on compiled NLP functions."""
        if self.rti is not None:
            return self.rti.compiled
        plugin = {"ipopt": "ipopt", "fatrop": "fatrop"}.get(self.solver_name, "sqpmethod")
        return self.libraries.get(plugin) is not None

    def _hessian_option(self, full: bool = False) -> dict:
        """The Gauss-Newton Hessian (the cost's curvature only) for the solver, if chosen:
        its upper triangle (IPOPT) or, ``full``, the symmetric matrix (SQP, which refuses
        a triangle: "Hessian must be symmetric")."""
        if self._gn_hessian is None:
            return {}
        return {"hess_lag": self._gn_hessian_full if full else self._gn_hessian}

    def _sqp(self, options: CecOptions) -> ca.Function:
        dual_tol = options.dual_tol if options.dual_tol > 0 else (
            GN_DUAL_TOL if self.hessian == "gauss-newton" else options.tol)
        return self._nlpsol("cec_sqp", "sqpmethod", {**self._hessian_option(full=True),
            "print_time": False, "print_header": False, "print_iteration": False,
            "print_status": False, "error_on_fail": False, "calc_lam_p": False,
            "max_iter": options.max_iter, "tol_pr": options.tol, "tol_du": dual_tol,
            "min_step_size": 1e-10,
            "convexify_strategy": "eigen-clip", "convexify_margin": 1e-6,
            "qpsol": "qrqp",
            "qpsol_options": {"print_iter": False, "print_header": False,
                              "print_info": False, "error_on_fail": False,
                              "max_iter": QP_MAX_ITER},
        })

    def _fatrop(self, options: CecOptions, warm: bool) -> ca.Function:
        """FATROP on the stage-ordered NLP, its structure given (``manual``); from a
        ``warm`` start or not (the same compiled library either way)."""
        st = self.stagewise
        fatrop = {"print_level": 0, "max_iter": options.max_iter, "tol": FATROP_TOL}
        if warm:
            mu = FATROP_WARM_MU.get(self.problem.model.name, FATROP_WARM["mu_init"])
            fatrop.update({**FATROP_WARM, "mu_init": mu})
        return self._nlpsol("cec_fatrop_warm" if warm else "cec_fatrop", "fatrop", {
            "structure_detection": "manual", **st.structure, "equality": st.equality,
            "print_time": False, "fatrop": fatrop}, source=st)

    def _ipopt(self, warm_start: bool, max_iter: int) -> ca.Function:
        tol = self.problem.options.tol
        ipopt = {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": tol}
        if warm_start:
            ipopt.update({"warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
                          "warm_start_mult_bound_push": 1e-6, "mu_init": 1e-3})
        # Not compiled as the rescue of FATROP's (rare calls; a second compile).
        return self._nlpsol("cec_ipopt", "ipopt", {"print_time": False, "ipopt": ipopt,
                                                   **self._hessian_option()},
                            codegen=self.stagewise is None)

    @property
    def rescue_solver(self) -> ca.Function:
        """IPOPT from a cold start on the same NLP, for the rare step the primary solver
        fails on (built on first use)."""
        if self._rescue is None:
            self._rescue = self._ipopt(False, max(self.problem.options.max_iter,
                                                  RESCUE_MAX_ITER))
        return self._rescue

    def call(self, w0: np.ndarray, p: np.ndarray, lam_x0: np.ndarray, lam_g0: np.ndarray,
             rescue: bool = False, cold: bool = False
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One solve from a primal-dual guess (``cold``: a guess with no history): (w,
        g(w), lam_x, lam_g); see :meth:`stats` for its status. The arguments go in as a
        list of numpy arrays and the results come out as their nonzeros: a DM built in
        Python for each argument and a dense copy of each result cost 0.3 ms a call
        (measured), a third of that this way."""
        if self.rti is not None and not (rescue or cold):
            self.last_solver = None
            w = self.rti.solve(w0, p)
            if w is None:
                w = np.full(self.problem.nw, np.nan)
            return w, np.zeros(self.problem.ng), np.zeros(self.problem.nw), np.zeros(
                self.problem.ng)
        solver = (self.rescue_solver if rescue else
                  self.cold_solver if cold and self.cold_solver is not None else self.solver)
        self.last_solver = solver
        st = self.stagewise
        if st is not None and not rescue:
            ws, lx, lg = st.to_stages(w0, p, lam_x0, lam_g0)
            out = solver.call([ws, p, *self._stage_bounds, lx, lg])
            return st.from_stages(*(np.array(out[i].nonzeros()) for i in (0, 2, 3, 4)))
        out = solver.call([w0, p, self._lbx, self._ubx, self._lbg, self._ubg, lam_x0,
                           lam_g0])
        return tuple(np.array(out[i].nonzeros()) for i in (0, 2, 3, 4))  # type: ignore[return-value]

    def stats(self) -> dict:
        """The last call's statistics, FATROP's iteration limit named as IPOPT's where its
        iterate is usable (from a cold start, ``FATROP_MAX_ITER``)."""
        if self.last_solver is None:  # the real-time iteration's: stopped by its QP
            rti = self.rti  # limit, an early stop (its plan satisfies the rows, see .rti)
            return {"return_status": rti.status, "iter_count": rti.qps,
                    "success": rti.status == "Solve_Succeeded", "violation": rti.violation}
        try:
            stats = dict(self.last_solver.stats())
        except RuntimeError:  # CasADi could not name the status (seen with qrqp): a failure
            return {"return_status": "unnamed", "success": False}
        status = str(stats.get("return_status", "unknown"))
        if self.stagewise is not None and self.last_solver is not self._rescue:
            cold = self.last_solver is self.cold_solver
            status = {"0": "Solve_Succeeded",
                      FATROP_MAX_ITER: ("Maximum_Iterations_Exceeded" if cold else
                                        "Maximum_Iterations_Exceeded_Warm")
                      }.get(status, f"fatrop_{status}")
        stats["return_status"] = status
        return stats


# Built solvers by (scenario fingerprint, options, model): a controller reset on the same
# problem, or a second controller with the same options, reuses them.
_CACHE: dict[tuple[str, CecOptions, PlantModel], CecSolvers] = {}
_CACHE_SIZE = 8


def build_solvers(scenario: Scenario, options: CecOptions,
                  model: PlantModel | None = None) -> CecSolvers:
    """The NLP and its solvers for ``scenario``, ``options`` and the plant's ``model`` (the
    Euler step when None), built on first use only."""
    model = model if model is not None else EulerModel()
    key = (scenario.fingerprint(), options, model)
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        value = value_table_for(scenario) if options.cost_to_go == "gpi" else None
        _CACHE[key] = CecSolvers(CecProblem(scenario, options, model, value))
    return _CACHE[key]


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
        U, E, s = pb.split(self.w)
        # Absolute predicted poses at old stages 1..T = new stages 0..T-1, plus one more.
        poses = E + self.ref[1:]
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
                cold: bool = False) -> Result | None:
        """One solver call with its status checked: (w, lam_x, lam_g), or None when it
        failed (an error, a non-finite result, or an early stop that is not feasible)."""
        pb, solvers = self.problem, self.solvers
        try:
            w, g, lam_x, lam_g = solvers.call(w0, p, lam_x0, lam_g0, rescue, cold)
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
            start = None
            if self.solvers.rti is not None:  # it reads the controls and slacks only
                result = self.attempt(self.shifted_controls(), None, None, p=p)
                rti = self.solvers.rti
                if (result is not None and 0 < options.rti_fallback < rti.moved):
                    # not converged where it matters: FATROP's full solve from its iterate
                    self.rti_fallbacks += 1
                    full = self.attempt(result[0], *self.zeros(), p=p, cold=True)
                    result = full if full is not None else result
            else:
                start = self.shifted(ref, e0[2], u_prev)
                result = self.attempt(*start, p=p)
            if result is None and self.solvers.stagewise is not None:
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
        E_old = self.problem.split(self.w)[1]
        start = E_old[0, :2] + self.ref[1, :2]  # where the old plan put the robot now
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
                "fallback_stops": self.fallback_stops, "rti_fallbacks": self.rti_fallbacks}


def _shift(a: np.ndarray) -> np.ndarray:
    """Rows (or entries) of ``a`` moved one place forward, the last one repeated."""
    if a.size == 0:
        return a
    return np.concatenate([a[1:], a[-1:]])
