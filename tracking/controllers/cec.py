"""Receding-horizon certainty-equivalent control (CEC): the report's discounted horizon-T
problem, built once as a parametric CasADi NLP and warm-started at every step.

At step k the controller solves, for the measured error e (heading wrapped) and the
reference window r_k..r_{k+T} (headings unwrapped along it)::

    min  Σ_{t=0}^{T-1} γ^t ℓ(e_t, u_t) + q_T(e_T) + ρ·Σ_t s_t
    s.t. e_0 = e,  e_{t+1} = g(t, e_t, u_t, 0),  u_t ∈ U,
         ‖p_t - c_i‖ ≥ r_i + radius + margin - s_t     for every obstacle i,
         p_t inside the walls by radius + margin, give or take s_t,     s_t ≥ 0,

where p_t = p̃_t + r_t, ℓ and q_T are the stage and terminal costs of
:mod:`tracking.problem.dynamics` and g its error dynamics (no second copy here). The position
constraints apply at t = 1..T-1 as in the report's code (t = 0 is the measured
position; ``constrain_final`` adds t = T, and T = 1 constrains t = 1). The slacks with
the exact (L1) penalty ρ leave the solution unchanged whenever the hard problem is
feasible (any ρ above the constraints' multipliers does), and keep it feasible when noise
pushes the robot inside the margin.

Solvers (``solver``): ``auto`` (default) is ``sqp`` for the Euler step and ``ipopt`` for a
model with an actuator response (MuJoCo's identified model), on whose QPs qrqp fails too
often near obstacles. ``hessian``: exact (``auto``), or ``gauss-newton`` (the cost's own
curvature: cheaper per iteration on the RK4 model, less robust).
``sqp`` — CasADi ``sqpmethod`` with the ``qrqp``
active-set QP solver, exact Hessian convexified by eigenvalue clipping; ``ipopt`` — the
report's solver on the same NLP. Both start from the previous primal-dual solution
shifted by one step. Every call checks the solver's status. An iterate that stopped
early (iteration limit, tiny step) but satisfies every constraint to ``feasibility_tol``
is used and counted as inexact; anything else fails, and the step is retried: from a
cold start, then (``rescue``) with IPOPT from a cold start, which also makes the very
first step. If all fail, the controller applies its previous plan shifted by one step
(a stop when it has none), counts it in ``solver_failures``, and never returns a NaN or
an out-of-range control.
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist
from typing import Any, Literal

import casadi as ca
import numpy as np

from tracking.controllers.base import Controller
from tracking.core.errors import OptionError
from tracking.plants.prediction import EulerModel, PlantModel
from tracking.problem.dynamics import error_state, stage_cost, terminal_cost, wrap_angle
from tracking.problem.scenario import Scenario

SOLVERS = ("auto", "sqp", "ipopt")
HESSIANS = ("auto", "exact", "gauss-newton")
# Dual tolerance of SQP with the Gauss-Newton Hessian, whose dual residual converges
# linearly: 3e-3 tracks as well as 1e-4 (measured in MuJoCo, 3 seeds) at 1.4 ms a step.
GN_DUAL_TOL = 3e-3
RESCUE_MAX_ITER = 500  # iterations of the cold IPOPT rescue (at least; or max_iter)
# Active-set iterations per QP: a QP that cycles past this is a failed SQP step (retried),
# not a 0.5 s stall (seen at 1000, the qrqp default).
QP_MAX_ITER = 100
ESCAPE_SPEED = 0.02  # [m/s]: a first move no faster than this stands still
ESCAPE_AFTER = 2  # steps parked inside the margin before the escape guesses are tried
# Solver statuses after which an iterate is usable if it is feasible (an early stop).
_EARLY_STOPS = {"Maximum_Iterations_Exceeded", "Search_Direction_Becomes_Too_Small",
                "Solved_To_Acceptable_Level"}


MAX_HORIZON = 50  # steps; the NLP's size and the time per step grow with it


@dataclass(frozen=True)
class CecOptions:
    """Controller settings (``--set cec.KEY=VALUE``); the problem's numbers (cost weights,
    control limits, obstacles) come from the scenario."""

    horizon: int = 10  # T, control steps predicted
    margin: float = 0.15  # [m] added to every obstacle radius plus footprint, and to walls
    slack_penalty: float = 1e4  # ρ, cost per metre of constraint violation (exact L1)
    solver: Literal["auto", "sqp", "ipopt"] = "auto"  # sqp, or ipopt for an actuated model
    # The Hessian: exact (auto), or the cost's alone (gauss-newton: cheaper on an RK4
    # model, less robust).
    hessian: Literal["auto", "exact", "gauss-newton"] = "auto"
    dual_tol: float = -1.0  # SQP's dual tolerance; <= 0: tol, or GN_DUAL_TOL with Gauss-Newton
    max_iter: int = 30  # solver iterations per step
    tol: float = 1e-4  # optimality tolerance (SQP: primal and dual; IPOPT: tol)
    feasibility_tol: float = 1e-6  # largest constraint violation of a usable early stop
    constrain_final: bool = False  # also constrain the final predicted position p_T
    warm_start: bool = True  # start from the previous solution shifted by one step
    rescue: bool = True  # IPOPT from a cold start: first step and last retry of a failed one
    # Points inside each step's swept path kept clear of obstacles; -1: 1 on a plant that
    # moves continuously (MuJoCo), 0 on the report's plant, judged at the samples.
    path_points: int = -1
    # Parked inside the margin (plans that stand still there for ESCAPE_AFTER steps):
    # solve again from turn-away-then-drive guesses and keep the cheapest solution.
    escape: bool = True
    # [m] beyond the margin, the clearance within which a standstill counts as parked;
    # -1: the chance tightening's largest (a plan that waits there violates its later
    # stages' margins).
    escape_margin: float = -1.0
    # A solution whose first step runs into an obstacle or wall is solved again, then
    # replaced by a stop turning as planned (``vetoes``, ``stops``).
    veto: bool = True
    # Chance-constraint tightening: the margin of stage t grows by z·σ·(√min(t, S) − 1),
    # σ the scenario's position noise, z the normal quantile of 1 − chance_eps, S
    # chance_stages (the open-loop spread of a plan that the next solves correct); 0: off.
    chance_eps: float = 1e-3
    chance_stages: int = 3

    def __post_init__(self):
        if self.horizon < 1:
            raise OptionError("horizon", f"must be >= 1, got {self.horizon}")
        if self.horizon > MAX_HORIZON:
            raise OptionError("horizon", f"must be <= {MAX_HORIZON} steps (the NLP and its "
                              f"time per step grow with it), got {self.horizon}")
        if not np.isfinite(self.margin) or self.margin < 0:
            raise OptionError("margin", f"must be a finite number >= 0 [m], got {self.margin}")
        if not np.isfinite(self.slack_penalty) or self.slack_penalty <= 0:
            raise OptionError("slack_penalty", f"must be > 0, got {self.slack_penalty}")
        if self.hessian not in HESSIANS:
            raise OptionError("hessian", f"must be one of {', '.join(HESSIANS)}, "
                              f"got {self.hessian!r}")
        if not np.isfinite(self.dual_tol):
            raise OptionError("dual_tol", f"must be a finite number, got {self.dual_tol}")
        if self.solver not in SOLVERS:
            raise OptionError("solver", f"must be one of {', '.join(SOLVERS)}, "
                              f"got {self.solver!r}")
        if self.max_iter < 1:
            raise OptionError("max_iter", f"must be >= 1, got {self.max_iter}")
        if not -1 <= self.path_points <= 8:
            raise OptionError("path_points", f"must be in -1..8 (-1: by plant), "
                              f"got {self.path_points}")
        if not (np.isfinite(self.chance_eps) and 0.0 <= self.chance_eps < 0.5):
            raise OptionError("chance_eps", f"must be in [0, 0.5) (0: no tightening), "
                              f"got {self.chance_eps}")
        if not (np.isfinite(self.escape_margin) and
                (self.escape_margin >= 0 or self.escape_margin == -1)):
            raise OptionError("escape_margin", f"must be >= 0 [m], or -1 (the tightening's "
                              f"largest), got {self.escape_margin}")
        if self.chance_stages < 1:
            raise OptionError("chance_stages", f"must be >= 1, got {self.chance_stages}")
        for key in ("tol", "feasibility_tol"):
            value = getattr(self, key)
            if not np.isfinite(value) or value <= 0:
                raise OptionError(key, f"must be > 0, got {value}")


class CecProblem:
    """The parametric NLP of one (scenario, options) pair and its solver, built once.

    Decision vector ``w = [u_0..u_{T-1}, e_1..e_T, s]`` (controls, predicted errors, one
    slack per constrained stage); parameter ``p = [e_0, r_0..r_T, u_{-1}]`` (the measured
    error, the reference window, one pose per row, and the command applied over the last
    period, which a plant with an actuator response remembers).

    The dynamics are the plant's prediction model ``model`` (:mod:`tracking.plants.prediction`):
    e_{t+1} = F(e_t + r_t, u_t, u_{t-1}) − r_{t+1}. Obstacle constraints hold at the
    stages and at ``path_points`` points of each step's chord up to the last constrained
    stage, there with the model's largest path-to-chord distance added (walls are
    convex, so the stages keep a straight step inside them)."""

    def __init__(self, scenario: Scenario, options: CecOptions, model: PlantModel):
        self.T = T = options.horizon
        self.options = options
        sc, c = scenario, scenario.cost
        last = T if options.constrain_final or T == 1 else T - 1
        self.stages = list(range(1, last + 1))
        S = len(self.stages)
        self.nu, self.ne, self.ns = 2 * T, 3 * T, S
        self.nw = self.nu + self.ne + self.ns

        U = ca.SX.sym("u", 2, T)
        E = ca.SX.sym("e", 3, T)
        s = ca.SX.sym("s", S)
        e0 = ca.SX.sym("e0", 3)
        ref = ca.SX.sym("ref", 3, T + 1)
        u_prev = ca.SX.sym("u_prev", 2)
        w = ca.vertcat(ca.vec(U), ca.vec(E), s)
        p = ca.vertcat(e0, ca.vec(ref), u_prev)
        self.model = model
        errs = [e0] + [E[:, t] for t in range(T)]

        Q, R = c.Q_matrix, c.R_matrix
        f = terminal_cost(errs[T], Q, c.q, c.heading)
        for t in range(T):
            f += c.gamma**t * stage_cost(errs[t], U[:, t], Q, c.q, R, c.heading)
        if S:
            f += options.slack_penalty * ca.sum1(s)

        prev = [u_prev] + [U[:, t] for t in range(T - 1)]
        n_path = options.path_points if options.path_points >= 0 else int(model.swept)
        self.path_points = n_path
        # The swept path of step t is kept clear through points of its chord, with the
        # model's largest path-to-chord distance added to their clearance (linear in the
        # decision variables: the exact path points stall qrqp, measured).
        self.chord_pad = model.chord_deviation(sc.dt, sc.robot.u_min, sc.robot.u_max) \
            if n_path else 0.0
        dyn, inside = [], []
        for t in range(T):
            pose = errs[t] + ref[:, t]
            dyn.append(E[:, t] - (model.step(pose, U[:, t], prev[t], sc.dt) - ref[:, t + 1]))
            nxt = E[:, t] + ref[:, t + 1]
            inside.append([pose + (i / (n_path + 1)) * (nxt - pose)
                           for i in range(1, n_path + 1)])
        xmin, xmax, ymin, ymax = sc.arena.bounds
        cons = []
        for i, t in enumerate(self.stages):
            pad = sc.robot.radius + options.margin + self.tightening(scenario, t)
            x, y = errs[t][0] + ref[0, t], errs[t][1] + ref[1, t]
            cons += [x - (xmin + pad) + s[i], (xmax - pad) - x + s[i],
                     y - (ymin + pad) + s[i], (ymax - pad) - y + s[i]]
            cons += [ca.sqrt((x - cx) ** 2 + (y - cy) ** 2) - (r + pad) + s[i]
                     for cx, cy, r in sc.arena.obstacles]
            for q in inside[t - 1]:  # the swept path of the step that ends at stage t
                cons += [ca.sqrt((q[0] - cx) ** 2 + (q[1] - cy) ** 2)
                         - (r + pad + self.chord_pad) + s[i]
                         for cx, cy, r in sc.arena.obstacles]
        self.n_dyn = 3 * T
        self.n_per_stage = 4 + (1 + n_path) * len(sc.arena.obstacles)
        g = ca.vertcat(*dyn, *cons)
        self.ng = g.shape[0]
        n_ineq = self.ng - self.n_dyn
        self.lbg = np.zeros(self.ng)
        self.ubg = np.concatenate([np.zeros(self.n_dyn), np.full(n_ineq, np.inf)])
        self.lbx = np.concatenate([np.tile(sc.robot.u_min, T), np.full(3 * T, -np.inf),
                                   np.zeros(S)])
        self.ubx = np.concatenate([np.tile(sc.robot.u_max, T), np.full(3 * T + S, np.inf)])

        self._lbx, self._ubx = ca.DM(self.lbx), ca.DM(self.ubx)
        self._lbg, self._ubg = ca.DM(self.lbg), ca.DM(self.ubg)

        self._nlp = nlp = {"x": w, "p": p, "f": f, "g": g}
        self._gn_hessian: ca.Function | None = None
        if options.hessian == "gauss-newton":
            lf, lg = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.shape[0])
            self._gn_hessian = ca.Function("cec_gn", [w, p, lf, lg],
                                           [ca.triu(lf * ca.hessian(f, w)[0])])
        self._objective = ca.Function("cec_f", [w, p], [f])
        self._constraints = ca.Function("cec_g", [w, p], [g])
        self._rescue: ca.Function | None = None
        self.solver_name = options.solver
        if options.solver == "auto":
            # qrqp's QPs on the identified model fail often enough near obstacles (retries,
            # slow cold rescues, one seed in 20 touching C2, measured) that IPOPT, which
            # solved every step of the same runs, is the default there.
            self.solver_name = "ipopt" if model.uses_previous_command else "sqp"
        # Gauss-Newton (the cost's curvature alone) is cheaper per iteration on the RK4
        # model (5.1 against 9.6 ms a step with IPOPT in MuJoCo) but failed a step and
        # tracked worse on one seed in three (measured): the default stays exact.
        self.hessian = "exact" if self._gn_hessian is None else "gauss-newton"
        dual_tol = options.dual_tol if options.dual_tol > 0 else (
            GN_DUAL_TOL if self.hessian == "gauss-newton" else options.tol)
        if self.solver_name == "ipopt":
            self.solver = self._ipopt(options.warm_start, options.max_iter)
        else:
            self.solver = ca.nlpsol("cec_sqp", "sqpmethod", nlp, {**self._hessian_option(),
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

    def tightening(self, scenario: Scenario, t: int) -> float:
        """The chance constraint's extra margin at stage t [m]: z·σ·(√min(t, S) − 1). The
        margin itself covers one step's noise; a plan's later stages carry the spread of
        several, up to S (``chance_stages``): beyond that the next solves correct it, and
        an open-loop √t closes the generated set's narrow passages (measured: tracking
        +41 % in MuJoCo)."""
        eps = self.options.chance_eps
        if eps <= 0:
            return 0.0
        z = NormalDist().inv_cdf(1.0 - eps)
        sigma = max(scenario.noise.sigma[:2])
        return z * sigma * (np.sqrt(min(t, self.options.chance_stages)) - 1.0)

    def _hessian_option(self) -> dict:
        """The Gauss-Newton Hessian (the cost's curvature only) for the solver, if chosen."""
        return {} if self._gn_hessian is None else {"hess_lag": self._gn_hessian}

    def _ipopt(self, warm_start: bool, max_iter: int) -> ca.Function:
        ipopt = {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": self.options.tol}
        if warm_start:
            ipopt.update({"warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
                          "warm_start_mult_bound_push": 1e-6, "mu_init": 1e-3})
        return ca.nlpsol("cec_ipopt", "ipopt", self._nlp,
                         {"print_time": False, "expand": True, "ipopt": ipopt,
                          **self._hessian_option()})

    @property
    def rescue_solver(self) -> ca.Function:
        """IPOPT from a cold start on the same NLP, for the rare step the primary solver
        fails on (built on first use)."""
        if self._rescue is None:
            self._rescue = self._ipopt(False, max(self.options.max_iter, RESCUE_MAX_ITER))
        return self._rescue

    def solve(self, w0: np.ndarray, p: np.ndarray, lam_x0: np.ndarray, lam_g0: np.ndarray,
              rescue: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One solve from a primal-dual guess: (w, g(w), lam_x, lam_g); see ``stats`` for
        its status. The bounds are handed over as prebuilt matrices and the arguments as a
        list, which halves the call's overhead against keyword arguments."""
        solver = self.rescue_solver if rescue else self.solver
        self.last_solver = solver
        out = solver.call([ca.DM(w0), ca.DM(p), self._lbx, self._ubx, self._lbg,
                           self._ubg, ca.DM(lam_x0), ca.DM(lam_g0)])
        return (out[0].full().ravel(), out[2].full().ravel(), out[3].full().ravel(),
                out[4].full().ravel())

    def objective(self, w: np.ndarray, p: np.ndarray) -> float:
        """The NLP's cost at ``w`` for parameters ``p``."""
        return float(self._objective(w, p))

    def with_feasible_slacks(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``w`` with each stage's slack the least that satisfies all of that stage's
        inequality constraints (the stages, walls and swept-path points)."""
        w = w.copy()
        if not self.ns:
            return w
        w[self.nu + self.ne:] = 0.0
        g = self._constraints(w, p).full().ravel()[self.n_dyn:].reshape(-1, self.n_per_stage)
        w[self.nu + self.ne:] = np.maximum(0.0, -g.min(axis=1))
        return w

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Controls (T, 2), predicted errors e_1..e_T (T, 3) and slacks of ``w``."""
        return (w[:self.nu].reshape(self.T, 2), w[self.nu:self.nu + self.ne].reshape(self.T, 3),
                w[self.nu + self.ne:])

    def violation(self, w: np.ndarray, g: np.ndarray) -> float:
        """The largest violation of any constraint or bound by ``w`` with values ``g``."""
        return float(max(np.max(self.lbg - g), np.max(g - self.ubg),
                         np.max(self.lbx - w), np.max(w - self.ubx), 0.0))


# Built problems by (scenario fingerprint, options): a controller reset on the same
# problem, or a second controller with the same options, reuses the solver.
_CACHE: dict[tuple[str, CecOptions, PlantModel], CecProblem] = {}
_CACHE_SIZE = 8


def build_problem(scenario: Scenario, options: CecOptions,
                  model: PlantModel | None = None) -> CecProblem:
    """The NLP and solver for ``scenario``, ``options`` and the plant's ``model`` (the
    Euler step when None), built on first use only."""
    model = model if model is not None else EulerModel()
    key = (scenario.fingerprint(), options, model)
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = CecProblem(scenario, options, model)
    return _CACHE[key]


class CecController(Controller):
    """Receding-horizon CEC; see the module docstring for the problem and the solvers."""

    name = "cec"
    avoids_obstacles = True
    Options = CecOptions

    def reset(self, scenario: Scenario, model: PlantModel | None = None) -> None:
        super().reset(scenario, model)
        self.problem = build_problem(scenario, self.options, self.model)
        if self.options.rescue:  # built here, not inside the first step that needs it
            _ = self.problem.rescue_solver
        # The command applied over the last period: the robot starts at rest.
        self._u_prev = np.clip(np.zeros(2), scenario.robot.u_min, scenario.robot.u_max)
        T = self.options.horizon
        # The reference over the whole run and a horizon beyond, headings unwrapped once;
        # a window is a slice of it moved to the branch of its first (wrapped) heading.
        self._refs = scenario.reference.sample(np.arange(scenario.steps + T + 1))
        self._refs[:, 2] = np.unwrap(self._refs[:, 2])
        self._w: np.ndarray | None = None  # last solution (or shifted plan)
        self._lam_x = np.zeros(self.problem.nw)
        self._lam_g = np.zeros(self.problem.ng)
        self._ref: np.ndarray | None = None  # the window that solution belongs to
        self._plan: np.ndarray | None = None
        self.iterations: list[int] = []
        self.statuses: dict[str, int] = {}  # solver return status -> calls
        self.inexact_solves = 0
        self.retries = 0
        self.rescues = 0
        self.fallback_stops = 0
        self.escapes = 0
        self.vetoes = 0  # solutions whose first step collides, solved again
        self.stops = 0  # ... and still colliding: stopped (turning as planned) instead
        self._parked_for = 0  # consecutive steps parked inside the margin
        self._parked_extra = self.options.escape_margin if self.options.escape_margin >= 0 \
            else max((self.problem.tightening(scenario, t) for t in self.problem.stages),
                     default=0.0)

    def window(self, k: int) -> np.ndarray:
        """Reference poses r_k..r_{k+T} (T+1, 3), the first heading wrapped, the rest
        unwrapped from it (equal to ``reference.window(k, T+1)``)."""
        T = self.options.horizon
        if k + T + 1 > len(self._refs):
            return self.scenario.reference.window(k, T + 1)
        ref = self._refs[k:k + T + 1].copy()
        ref[:, 2] -= ref[0, 2] - wrap_angle(ref[0, 2])
        return ref

    # ------------------------------------------------------------------ warm start
    def _shifted(self, ref: np.ndarray, e0_heading: float | None) -> tuple:
        """The last solution moved one step on: primal (the final control repeated and
        the final state propagated with the shared model), multipliers stage by stage."""
        pb = self.problem
        U, E, s = pb.split(self._w)
        # Absolute predicted poses at old stages 1..T = new stages 0..T-1, plus one more.
        poses = E + self._ref[1:]
        last_prev = U[-2] if len(U) > 1 else self._u_prev
        poses = np.vstack([poses, self.model.step(poses[-1], U[-1], last_prev,
                                                  self.scenario.dt)])
        E_new = poses[1:] - ref[1:]
        if e0_heading is not None:  # stay on the 2π branch of the measured heading error
            E_new[:, 2] += 2 * np.pi * np.round((e0_heading - (poses[0, 2] - ref[0, 2]))
                                                / (2 * np.pi))
        w = np.concatenate([_shift(U).ravel(), E_new.ravel(), _shift(s)])
        lu, le, ls = pb.split(self._lam_x)
        lam_x = np.concatenate([_shift(lu).ravel(), le.ravel(), _shift(ls)])
        dyn = self._lam_g[:pb.n_dyn].reshape(pb.T, 3)
        cons = self._lam_g[pb.n_dyn:].reshape(-1, pb.n_per_stage)
        lam_g = np.concatenate([_shift(dyn).ravel(), _shift(cons).ravel()])
        return w, lam_x, lam_g

    def _cold(self, e0: np.ndarray, ref: np.ndarray, p: np.ndarray,
              U: np.ndarray | None = None) -> np.ndarray:
        """A guess that needs no history: the robot standing still (v = 0, ω = 0, or the
        nearest allowed values) with the least slacks that satisfy every constraint for
        the parameters ``p`` (the swept path's and the tightened margins included), so a
        feasible plan of the NLP. Unlike a guess on the reference (which runs 0.3 m inside
        C1), it starts the solver outside the obstacles, away from plans that cut through
        them. ``U`` (T, 2): other controls."""
        pb, sc = self.problem, self.scenario
        if U is None:
            U = np.tile(np.clip(np.zeros(2), sc.robot.u_min, sc.robot.u_max), (pb.T, 1))
        poses = [e0 + ref[0]]
        prev = self._u_prev
        for t in range(pb.T):
            poses.append(self.model.step(poses[-1], U[t], prev, sc.dt))
            prev = U[t]
        poses = np.array(poses)
        w = np.concatenate([U.ravel(), (poses[1:] - ref[1:]).ravel(), np.zeros(pb.ns)])
        return pb.with_feasible_slacks(w, p)

    # ------------------------------------------------------------------ control
    def act(self, k: int, state: np.ndarray) -> np.ndarray:
        pb = self.problem
        ref = self.window(k)
        e0 = error_state(state, ref[0])
        if not np.all(np.isfinite(e0)):
            return self._fallback(ref, None)
        warm = self._w is not None and self.options.warm_start
        p = np.concatenate([e0, ref.ravel(), self._u_prev])
        zeros_x, zeros_g = np.zeros(pb.nw), np.zeros(pb.ng)

        def cold() -> np.ndarray:
            return self._cold(e0, ref, p)

        if warm:
            result = self._solve(*self._shifted(ref, e0[2]), p=p)
            if result is None:
                # The warm start led the solver astray (seen when noise moves the robot
                # into the margin): a retry from a cold start.
                self.retries += 1
                result = self._solve(cold(), zeros_x, zeros_g, p=p)
        elif self.options.warm_start and self.options.rescue:
            result = None  # the first call: IPOPT below handles a cold start best
        else:
            result = self._solve(cold(), zeros_x, zeros_g, p=p)
        if result is None and self.options.rescue:
            self.rescues += int(warm)
            result = self._solve(cold(), zeros_x, zeros_g, p=p, rescue=True)
        if result is None:
            return self._fallback(ref, e0[2])
        parked = self.options.escape and self._parked(result[0], state)
        self._parked_for = self._parked_for + 1 if parked else 0
        if self._parked_for >= ESCAPE_AFTER:
            result = self._escape(result, e0, ref, state, p)
        w, lam_x, lam_g = result
        hits = self.options.veto and self._hits_next(state, w[:2])
        if hits and self.options.rescue:
            # A plan whose first step runs into an obstacle or a wall (seen: an early stop
            # with a large first-stage slack accepted as feasible, the robot driven 0.12 m
            # into an obstacle): IPOPT from a cold start, once.
            self.vetoes += 1
            again = self._solve(cold(), zeros_x, zeros_g, p=p, rescue=True)
            if again is not None and not self._hits_next(state, again[0][:2]):
                (w, lam_x, lam_g), hits = again, False
        self._w, self._ref, self._lam_x, self._lam_g = w, ref, lam_x, lam_g
        self._plan = _positions(pb, w, ref, e0)
        u = w[:2]
        if hits:
            stop = np.clip([0.0, u[1]], self.scenario.robot.u_min, self.scenario.robot.u_max)
            if not self._hits_next(state, stop):  # stop and turn as planned instead
                self.stops += 1
                u = stop
        return self._applied(u)

    def _hits_next(self, state: np.ndarray, u: np.ndarray) -> bool:
        """True when the model's step from ``state`` under ``u`` (its end, and on a plant
        that moves continuously the path's midpoint) ends inside an obstacle or a wall
        while the robot is clear of them now."""
        sc = self.scenario
        radius = sc.robot.radius
        if sc.arena.clearance(state[:2], radius) < 0.0:
            return False  # already in contact: the plan's job is to get out
        poses = self.model.path(state, u, self._u_prev, sc.dt, 2 if self.model.swept else 1)
        return bool(min(sc.arena.clearance(np.asarray(q)[:2], radius) for q in poses) < 0.0)

    def _applied(self, u: np.ndarray) -> np.ndarray:
        """The command returned, clipped to the box and remembered as the previous one."""
        sc = self.scenario
        self._u_prev = np.clip(u, sc.robot.u_min, sc.robot.u_max)
        return self._u_prev.copy()

    # ------------------------------------------------------------------ escape
    def _parked(self, w: np.ndarray, state: np.ndarray) -> bool:
        """True when the plan's first move stands still (v below ESCAPE_SPEED) with the robot
        inside its margin: the standstill that noise walks into an obstacle, a local
        minimum of the NLP (at v = 0 turning away moves nothing, so no gradient says to)."""
        sc = self.scenario
        U = self.problem.split(w)[0]
        if U[0, 0] > ESCAPE_SPEED:
            return False
        pad = sc.robot.radius + self.options.margin + self._parked_extra
        return bool(sc.arena.clearance(state[:2], pad) < 0.0)

    def _escape_guesses(self, state: np.ndarray) -> list[np.ndarray]:
        """Controls that turn in place for as many steps as the turn needs, then drive at
        full speed: away from the nearest obstacle or wall (turning either way), and along
        it (either tangent, turning the shorter way), which keeps nearer a reference that
        runs past or through it."""
        sc, T = self.scenario, self.problem.T
        clear = sc.arena.clearances(state[:2], sc.robot.radius)
        i = int(np.argmin(clear))
        obstacles = sc.arena.obstacles
        if i < len(obstacles):  # away from the nearest obstacle's centre
            cx, cy, _ = obstacles[i]
            away = np.arctan2(state[1] - cy, state[0] - cx)
        else:  # the nearest wall: into the arena, normal to it
            away = (np.pi, 0.0, -np.pi / 2, np.pi / 2)[i - len(obstacles)]
        v_max, w_lo, w_hi = sc.robot.v_range[1], sc.robot.w_range[0], sc.robot.w_range[1]
        guesses = []
        turns = [(away, w_hi), (away, w_lo)]
        for side in (np.pi / 2, -np.pi / 2):
            target = away + side
            turns.append((target, w_hi if wrap_angle(target - state[2]) > 0 else w_lo))
        for target, w in turns:
            turn = wrap_angle(target - state[2])
            need = turn if w > 0 else -turn
            need = need % (2 * np.pi)
            n = int(np.clip(np.ceil(need / (abs(w) * sc.dt) - 1e-9), 0, T - 1))
            U = np.tile([0.0, 0.0], (T, 1))
            U[:n] = [max(sc.robot.v_range[0], 0.0), w]
            U[n:] = [v_max, 0.0]
            guesses.append(np.clip(U, sc.robot.u_min, sc.robot.u_max))
        return guesses

    def _escape(self, result: tuple, e0: np.ndarray, ref: np.ndarray, state: np.ndarray,
                p: np.ndarray) -> tuple:
        """Solve again from escape guesses (:meth:`_escape_guesses`); keep the solution of
        least cost (the parked one included). Outside the margin proper (in the chance
        tightening's band) the guesses are compared as they are, without solving: a solve
        from each cost up to 40 ms a step there, mostly for nothing (noise off on the
        default scenario: p99 4.8 -> 40 ms, no escape taken)."""
        pb, sc = self.problem, self.scenario
        best, best_f = result, pb.objective(result[0], p)
        inside = sc.arena.clearance(state[:2], sc.robot.radius + self.options.margin) < 0.0
        for U in self._escape_guesses(state):
            w0 = self._cold(e0, ref, p, U)
            cand = self._solve(w0, np.zeros(pb.nw), np.zeros(pb.ng), p=p) if inside else None
            # A guess is a feasible plan of the NLP itself (the model's rollout, slacks
            # that satisfy every constraint): when the solver stops short from it (seen:
            # the iteration limit on every escape of a parked MuJoCo run), it is kept.
            for w, lam_x, lam_g in ([cand] if cand is not None else []) + \
                    [(w0, np.zeros(pb.nw), np.zeros(pb.ng))]:
                f = pb.objective(w, p)
                if f < best_f - 1e-9:
                    best, best_f = (w, lam_x, lam_g), f
        self.escapes += int(best is not result)
        return best

    def _solve(self, w0, lam_x0, lam_g0, *, p, rescue: bool = False) -> tuple | None:
        """One solver call with its status checked: (w, lam_x, lam_g), or None when it
        failed (an error, a non-finite result, or an early stop that is not feasible)."""
        pb = self.problem
        try:
            w, g, lam_x, lam_g = pb.solve(w0, p, lam_x0, lam_g0, rescue)
        except RuntimeError:  # an evaluation error inside the solver
            return None
        try:
            stats = pb.last_solver.stats()
        except RuntimeError:  # CasADi could not name the status (seen with qrqp): a failure
            stats = {"return_status": "unnamed", "success": False}
        self.iterations.append(int(stats.get("iter_count", 0)))
        status = str(stats.get("return_status", "unknown"))
        self.statuses[status] = self.statuses.get(status, 0) + 1
        if not np.all(np.isfinite(w)):
            return None
        if not stats.get("success", False):
            if not (status in _EARLY_STOPS
                    and pb.violation(w, g) <= self.options.feasibility_tol):
                return None
            self.inexact_solves += 1
        return w, lam_x, lam_g

    def _fallback(self, ref: np.ndarray, e0_heading: float | None) -> np.ndarray:
        """A failed call: the previous plan shifted by one step, or a stop without one."""
        self.solver_failures += 1
        if self._w is None:
            self.fallback_stops += 1
            self._plan = None
            return self._applied(np.zeros(2))
        E_old = self.problem.split(self._w)[1]
        start = E_old[0, :2] + self._ref[1, :2]  # where the old plan put the robot now
        self._w, self._lam_x, self._lam_g = self._shifted(ref, e0_heading)
        self._ref = ref
        U, E, _ = self.problem.split(self._w)
        self._plan = np.vstack([start, E[:, :2] + ref[1:, :2]])
        u = U[0] if np.all(np.isfinite(U[0])) else np.zeros(2)
        return self._applied(u)

    def plan(self) -> np.ndarray | None:
        """Predicted positions p_0..p_T (T+1, 2) of the last solve, or of the previous plan
        shifted by one step after a failure; None before any plan exists."""
        return self._plan

    def info(self) -> dict[str, Any]:
        its = np.asarray(self.iterations or [0])
        return {"solver": self.problem.solver_name, "hessian": self.problem.hessian,
                "horizon": self.options.horizon,
                "margin": self.options.margin, "model": self.model.describe(),
                "path_points": self.problem.path_points,
                "iterations": {"mean": float(its.mean()), "median": float(np.median(its)),
                               "max": int(its.max())},
                "statuses": dict(self.statuses), "inexact_solves": self.inexact_solves,
                "retries": self.retries, "rescues": self.rescues,
                "fallback_stops": self.fallback_stops, "escapes": self.escapes,
                "vetoes": self.vetoes, "stops": self.stops}


def _positions(pb: CecProblem, w: np.ndarray, ref: np.ndarray, e0: np.ndarray) -> np.ndarray:
    E = np.vstack([e0, pb.split(w)[1]])
    return E[:, :2] + ref[:, :2]


def _shift(a: np.ndarray) -> np.ndarray:
    """Rows (or entries) of ``a`` moved one place forward, the last one repeated."""
    if a.size == 0:
        return a
    return np.concatenate([a[1:], a[-1:]])
