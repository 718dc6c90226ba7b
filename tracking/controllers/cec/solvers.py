"""CEC's solvers: which one, how it is built and compiled, and one call of it.

:class:`CecSolvers` chooses and compiles the solvers of one :class:`CecProblem` (built once
per scenario, options and model: :func:`build_solvers`): the primary one (the real-time
iteration, FATROP, SQP or IPOPT), FATROP's cold solve and the IPOPT rescue.
:mod:`.solve` decides which of them solves a step.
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
            self.solver_name = auto_solver(options)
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
             rescue: bool = False, cold: bool = False, full: bool = False
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One solve from a primal-dual guess (``cold``: a guess with no history; ``full``:
        FATROP's full solve where the real-time iteration is the solver): (w, g(w), lam_x,
        lam_g); see :meth:`stats` for its status. The arguments go in as a
        list of numpy arrays and the results come out as their nonzeros: a DM built in
        Python for each argument and a dense copy of each result cost 0.3 ms a call
        (measured), a third of that this way."""
        if self.rti is not None and not (rescue or cold or full):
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
