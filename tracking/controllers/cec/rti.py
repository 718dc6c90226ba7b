"""CEC's real-time iteration (``cec.solver=rti``): Gauss-Newton SQP on the condensed NLP,
one small dense QP per iteration, a few iterations a step at most.

The NLP is :class:`CecProblem`'s (the same cost, the same plant model, the same position
constraints, built by the same methods on the same parameters ``p``), with the predicted
errors eliminated: e_{t+1} = F(e_t + r_t, u_t, u_{t-1}) − r_{t+1} is rolled out from the
controls (single shooting), so the variables are ``z = [u_0..u_{T-1}, s(, b)]`` (controls,
slacks and, where it costs less than the slack, the tightening band) and the dynamics hold
exactly at every iterate. One iteration linearizes at z:

    min_Δ  ½ Δᵀ H Δ + ∇f(z)ᵀ Δ   s.t.  c(z) + ∇c(z) Δ ≥ 0,  z_min ≤ z + Δ ≤ z_max,

with H the Gauss-Newton Hessian: the cost's own curvature through the rollout's
sensitivities J = ∂e/∂u, H = H_uu + Jᵀ H_ee J (the heading term's curvature clipped at
zero where it turns negative, so H is positive semidefinite), no curvature of the
dynamics or the obstacle distances (a linearized distance ‖p − c‖ ≥ r is the tangent
half-plane, which lies inside the free set), and ``SLACK_CURVATURE`` on the slacks, whose
cost is linear, so that the QP is strictly convex. DAQP (a dual active-set solver,
bundled in CasADi's wheel) solves it. The step is taken whole (``line_search`` off, as a
real-time iteration does), or (on) the first of α = 1, ½ of it whose exact L1 merit
(the cost with each stage's least slack and band that satisfy its rows) is no higher
than the iterate's, else α = ¼: full steps oscillated by 0.1–0.4 around FATROP's plan on
a state far from the reference, and the merit's choice reaches it (measured). The
iterations stop when a step moves no control more than ``step_tol`` or after
``max_qps``; either way the plan returned carries those least slacks and band, so it
satisfies the NLP's rows (the QP's slacks satisfy its linearized rows only), and one
stopped by ``max_qps`` is an early stop, counted as inexact.

One iteration (linearization, QP, step and its choice, the new rollout) is one CasADi
function of (z, p), written as C with DAQP's own C linked from CasADi's wheel, compiled
and cached on disk like CEC's other libraries (:func:`compiled_call`: a call costs a few
µs, where a CasADi call from Python costs ~0.1 ms and its dense matrices' conversion
0.5 ms), or interpreted where no compiler is found. The derivatives go by the chain rule:
each step's Jacobians (7 directions), their products for J, then the cost's and the rows'
derivatives in the errors (no model in them) carried by J. The solve policy
(:mod:`.solve`) starts it from the previous solution's controls and slacks shifted by one
step, and when it fails (a QP that DAQP cannot solve, a non-finite number) retries the
step with FATROP's full solve from the shifted solution, then as FATROP's steps are.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from tracking.controllers.cec.problem import CecProblem
from tracking.core.codegen import casadi_solver_flags, compiled_call

SLACK_CURVATURE = 1.0  # per m² of slack; against slack_penalty's 1e4 per m, negligible
STEP_TOL = 1e-3  # [control units] an iteration moving no control more than this: converged
MAX_QPS = 3  # QPs a step at most
# A QP solution violating its own linearized constraints by more than this has failed.
QP_FEASIBILITY = 1e-6


class RealTimeIteration:
    """Gauss-Newton SQP on the condensed NLP of ``pb`` (see the module docstring);
    :meth:`solve` maps a canonical ``w`` (:class:`CecProblem`'s order) to the next."""

    def __init__(self, pb: CecProblem, max_qps: int = MAX_QPS, step_tol: float = STEP_TOL,
                 line_search: bool = False, compile: bool = True,
                 directory: Path | None = None):
        """``compile``: generate and compile the iteration's C (cached in ``directory``,
        by default ``cache_root()/cec``); off, or where that fails, interpreted."""
        self.problem, self.max_qps, self.step_tol = pb, max_qps, step_tol
        self.line_search = line_search
        T, S = pb.T, pb.ns
        self.has_band = hb = S > 0 and pb.options.chance_penalty < pb.options.slack_penalty
        U, s = ca.SX.sym("u", 2, T), ca.SX.sym("s", S)
        band = ca.SX.sym("b", S) if hb else ca.DM.zeros(S)
        z = ca.vertcat(ca.vec(U), s, *([band] if hb else []))
        self.nz = z.shape[0]
        errs, J = self._rollout(U)
        H, grad, c, A = self._derivatives(U, s, band, z, errs, J)
        self.nc = c.shape[0]
        E = ca.horzcat(*errs[1:])
        lin = ca.Function("cec_rti_lin", [z, pb.p], [ca.densify(H), ca.densify(grad),
                                                     ca.densify(c), ca.densify(A)])
        # The rollout of z, its least slacks (and band) and its merit, one function (the
        # new iterate's, and a shorter step's where the line search needs it).
        roll = ca.Function("cec_rti_roll", [z, pb.p], [ca.vertcat(
            ca.vec(E), *self._merit(U, s, band, E, c))])
        self.n_roll = 3 * T + S * (1 + hb) + 1
        # Bounds of z: the control box, slacks >= 0, the band within its stage's bound.
        self.lbz = np.concatenate([pb.lbx[:2 * T], np.zeros(S * (1 + hb))])
        self.ubz = np.concatenate([pb.ubx[:2 * T], np.full(S, np.inf),
                                   pb.band_max if hb else np.zeros(0)])
        # Compiled, the iteration with DAQP's C (CasADi's wheel ships it); else
        # interpreted, with the scenario's numbers folded into the NLP's functions.
        self._call = (compiled_call(self._iteration(lin, roll), "cec",
                                    casadi_solver_flags("daqp"), directory)
                      if compile else None)
        self._roll_call = (compiled_call(roll, "cec", directory=directory)
                           if self._call is not None else None)
        self.compiled = self._call is not None and self._roll_call is not None
        if not self.compiled:
            fold = [pb._numbers], [ca.DM(pb.number_values)]
            lin, roll = (ca.Function(f.name(), [z, pb.p], ca.substitute(
                list(f.call([z, pb.p])), *fold)) for f in (lin, roll))
            self._interpreted, self._roll = self._iteration(lin, roll), roll
        self.qps = 0  # QPs of the last solve
        self.moved = 0.0  # the largest control change of its last QP
        self.violation = 0.0  # the plan's largest violation of the bounds
        self.status = "unsolved"

    def _rollout(self, U: ca.SX) -> tuple[list, ca.SX]:
        """The errors e_0..e_T rolled out from the controls ``U``, and their sensitivity
        J = ∂(e_1..e_T)/∂u (3T, 2T), by the chain rule through each step's Jacobians (a
        few directions a step, where differentiating the whole rollout sweeps it once per
        control)."""
        pb, T = self.problem, self.problem.T
        sym = pb.symbols
        e0, ref, u_prev, dt = sym["e0"], sym["ref"], sym["u_prev"], sym["dt"]
        xs, us, ups = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("u_prev", 2)
        nxt = pb.model.step(xs, us, ups, dt)
        step = ca.Function("step", [xs, us, ups, dt], [
            nxt, ca.jacobian(nxt, xs), ca.jacobian(nxt, us), ca.jacobian(nxt, ups)])
        errs, prev, rows = [e0], u_prev, []
        Jt = ca.SX.zeros(3, 2 * T)  # ∂e_t/∂u
        for t in range(T):
            nxt, At, Bt, Ct = step(errs[t] + ref[:, t], U[:, t], prev, dt)
            errs.append(nxt - ref[:, t + 1])
            Jt = At @ Jt
            Jt[:, 2 * t:2 * t + 2] += Bt
            if t > 0:
                Jt[:, 2 * t - 2:2 * t] += Ct
            rows.append(Jt)
            prev = U[:, t]
        return errs, ca.vertcat(*rows)

    def _derivatives(self, U, s, band, z, errs: list, J: ca.SX) -> tuple:
        """The QP's data at z: the Gauss-Newton Hessian, the cost's gradient, the position
        rows and their Jacobian. The cost and the rows are built as functions of free
        errors (whose chord points follow from them), so their derivatives hold no model;
        J carries them to the controls."""
        pb, T = self.problem, self.problem.T
        sym = pb.symbols
        e0, ref, offsets = sym["e0"], sym["ref"], sym["offsets"]
        n_path = pb.path_points
        Ev = ca.SX.sym("ev", 3, T)
        free = [e0] + [Ev[:, t] for t in range(T)]
        inside = [[free[t] + ref[:, t] + (i / (n_path + 1)) *
                   (free[t + 1] + ref[:, t + 1] - free[t] - ref[:, t])
                   for i in range(1, n_path + 1)] for t in range(T)]
        cost_errs = [e0] + [ca.vertcat(Ev[:2, t] + offsets[:, t], Ev[2, t]) for t in range(T)]
        f = pb._cost(pb.scenario, cost_errs, U, s, band)
        c = ca.vertcat(*pb._positions(pb.scenario, free, ref, inside, s + band))
        ev = ca.vec(Ev)
        H_ee = ca.hessian(f, ev)[0]
        for i in range(2, 3 * T, 3):  # the heading term's curvature, clipped at zero
            H_ee[i, i] = ca.fmax(H_ee[i, i], 0.0)
        H_uu = ca.hessian(f, ca.vec(U))[0]
        g_e, g_z = ca.gradient(f, ev), ca.gradient(f, z)
        A_e, A_z = ca.jacobian(c, ev), ca.jacobian(c, z)
        H_ee, H_uu, g_e, g_z, A_e, A_z, c = ca.substitute(
            [H_ee, H_uu, g_e, g_z, A_e, A_z, c], [ev], [ca.vertcat(*errs[1:])])
        n_extra = self.nz - 2 * T
        J_z = ca.horzcat(J, ca.SX.zeros(3 * T, n_extra))
        H = ca.blockcat([[H_uu + J.T @ H_ee @ J, ca.SX.zeros(2 * T, n_extra)],
                         [ca.SX.zeros(n_extra, 2 * T), SLACK_CURVATURE * ca.SX.eye(n_extra)]])
        return H, g_z + J_z.T @ g_e, c, A_z + A_e @ J_z

    def _merit(self, U, s, band, E: ca.SX, c: ca.SX) -> list:
        """Each stage's least slack (and band) that satisfy its rows ``c`` (the band, the
        cheaper, first up to its bound), and the exact L1 merit: the cost with them."""
        pb, T, S = self.problem, self.problem.T, self.problem.ns
        e0, offsets = pb.symbols["e0"], pb.symbols["offsets"]
        slacks = ca.vertcat(s, *([band] if self.has_band else []))
        c0 = ca.substitute(c, slacks, ca.DM.zeros(slacks.shape[0]))
        npr = pb.n_per_stage
        need = ca.vertcat(*[ca.fmax(0.0, -ca.mmin(c0[i * npr:(i + 1) * npr]))
                            for i in range(S)]) if S else ca.DM.zeros(0)
        b_least = ca.fmin(need, ca.DM(pb.band_max)) if self.has_band else ca.DM.zeros(S)
        s_least = need - b_least
        errs = [e0] + [ca.vertcat(E[:2, t] + offsets[:, t], E[2, t]) for t in range(T)]
        merit = pb._cost(pb.scenario, errs, U, s_least, b_least)
        return [s_least, *([b_least] if self.has_band else []), merit]

    def _iteration(self, lin: ca.Function, roll: ca.Function) -> ca.Function:
        """One iteration as one function of (z, p): linearize, solve the QP, take the whole
        step; its output ``[z⁺, roll(z⁺), ‖Δu‖∞, Σ, v]`` (roll: the errors, the least
        slacks and band, the merit), Σ a sum of all its
        numbers (NaN when any is), v the QP solution's largest violation of its own
        constraints and bounds."""
        nz, nc = self.nz, self.nc
        # A QP DAQP does not solve fails the call, compiled (the generated C returns 1)
        # and interpreted (an error) alike.
        qp = ca.conic("cec_rti_qp", "daqp", {"h": ca.Sparsity.dense(nz, nz),
                                             "a": ca.Sparsity.dense(nc, nz)},
                      {"error_on_fail": True, "print_time": False})
        z, p = ca.MX.sym("z", nz), ca.MX.sym("p", self.problem.np)
        H, g, c, A = lin(z, p)
        lbz, ubz = ca.DM(self.lbz), ca.DM(self.ubz)
        step = qp(h=H, g=g, a=A, lba=-c, uba=ca.DM.inf(nc), lbx=lbz - z, ubx=ubz - z)["x"]
        violation = ca.mmax(ca.vertcat(-(c + A @ step), lbz - z - step, z + step - ubz, 0))
        znew = ca.fmin(ca.fmax(z + step, lbz), ubz)
        n_u = 2 * self.problem.T
        # A sum that any NaN of the QP's data or solution makes NaN (max and clipping skip
        # them).
        check = ca.sum1(step) + ca.sum1(g) + ca.sum1(c) + ca.sum1(ca.vec(H)) + ca.sum1(
            ca.vec(A)) + ca.sum1(z)
        return ca.Function("cec_rti_step", [z, p], [ca.vertcat(
            znew, roll(znew, p), ca.mmax(ca.fabs(step[:n_u])), check, violation)])

    def _step(self, z: np.ndarray, p: np.ndarray) -> np.ndarray | None:
        """One iteration's output (see :meth:`_iteration`), None when its QP failed."""
        if self._call is not None:
            flag, out = self._call(z, p)
            return out if flag == 0 else None
        try:
            return np.asarray(self._interpreted(z, p)).ravel()
        except RuntimeError:
            return None

    def _rolled(self, z: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The rollout of ``z``: its errors, least slacks (and band) and merit."""
        if self._roll_call is not None:
            return self._roll_call(z, p)[1]
        return np.asarray(self._roll(z, p)).ravel()

    def to_z(self, w: np.ndarray) -> np.ndarray:
        """The condensed variables of a canonical ``w``."""
        pb = self.problem
        i = pb.nu + pb.ne
        parts = [w[:pb.nu], w[i:i + pb.ns]]
        if self.has_band:
            parts.append(w[i + pb.ns:])
        return np.clip(np.concatenate(parts), self.lbz, self.ubz)

    def to_w(self, z: np.ndarray, rolled: np.ndarray) -> np.ndarray:
        """The canonical ``w`` of the controls of ``z`` and their rollout ``rolled``
        (:meth:`_rolled`: the errors, 3T column-major, then the least slacks and band)."""
        pb = self.problem
        ne, ns = pb.ne, pb.ns
        band = rolled[ne + ns:ne + 2 * ns] if self.has_band else np.zeros(pb.nb)
        return np.concatenate([z[:pb.nu], rolled[:ne], rolled[ne:ne + ns], band])

    def solve(self, w0: np.ndarray, p: np.ndarray) -> np.ndarray | None:
        """Up to ``max_qps`` Gauss-Newton steps from ``w0``: the canonical ``w`` reached
        (its errors the exact rollout of its controls), or None when a QP failed."""
        z = self.to_z(w0)
        nz, nr = self.nz, self.n_roll
        self.qps, self.status = 0, "Maximum_Iterations_Exceeded"
        merit = self._rolled(z, p)[-1] if self.line_search else 0.0
        rolled = None
        for _ in range(self.max_qps):
            out = self._step(z, p)
            self.qps += 1
            if out is None or not (np.all(np.isfinite(out)) and out[-1] <= QP_FEASIBILITY):
                self.status = "rti_qp_failed"
                return None
            znew, rolled = out[:nz], out[nz:nz + nr]
            if self.line_search and rolled[-1] > merit:
                znew, rolled = self._shorter(z, znew, merit, p)
            z, merit = znew, rolled[-1]
            self.moved = float(out[-3])
            if self.moved <= self.step_tol:
                self.status = "Solve_Succeeded"
                break
        w = self.to_w(z, rolled)
        pb = self.problem
        self.violation = float(max(np.max(pb.lbx - w), np.max(w - pb.ubx), 0.0))
        return w

    def _shorter(self, z: np.ndarray, full: np.ndarray, merit: float, p: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Half the step from ``z`` to ``full`` if its merit is no higher than ``merit``,
        else a quarter (whatever its merit); with its rollout."""
        half = z + 0.5 * (full - z)
        rolled = self._rolled(half, p)
        if rolled[-1] <= merit:
            return half, rolled
        quarter = z + 0.25 * (full - z)
        return quarter, self._rolled(quarter, p)


__all__ = ["MAX_QPS", "SLACK_CURVATURE", "STEP_TOL", "RealTimeIteration"]
