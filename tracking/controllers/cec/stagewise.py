"""CEC's NLP ordered stage by stage, for FATROP (``cec.solver=fatrop``).

FATROP solves an optimal control problem in its own structure: variables
``x_0, u_0, x_1, u_1, …, x_T(, u_T)`` and, stage by stage, first the dynamics' gap
``x_{k+1} − f_k(x_k, u_k)``, then the stage's other constraints, which may depend on that
stage's ``x_k`` and ``u_k`` only. Its Riccati recursion then costs O(T) where a general
sparse factorization of the KKT system costs more.

:class:`StagewiseNlp` is :class:`CecProblem`'s NLP (the same cost, dynamics and position
constraints, built by the same methods on the same parameters ``p``) in that order:

* ``x_k = [e_k, u_{k-1}, ẽ_{k-1}]``: the error, plus the command applied over the last
  period where the model has an actuator response, plus the previous position error
  where the swept path is constrained (the chord of the step that ends at stage k);
* ``u_k = [v_k, ω_k, s_k, b_k]``: the controls, plus stage k's slack and tightening band
  where stage k is constrained (``u_T`` holds only those, with ``constrain_final``);
* stage 0 also pins ``x_0`` to the measured error and command (equality rows).

The copies are extra variables and rows, so a solution of one ordering is a solution of
the other. :meth:`to_stages` and :meth:`from_stages` carry a primal-dual point across
(index maps built once, used by each call of :mod:`.solvers`), so the solve policy's
warm start, status checks and rescue (:mod:`.solve`) keep working in the canonical
order. FATROP's settings (its warm and cold starts, tolerance, iteration limits) are kept
here too, with what chose them.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from tracking.controllers.cec.problem import CecProblem
from tracking.problem.scenario import Scenario

# FATROP at a warm start: the previous solution is near the new one, so a small barrier
# parameter and bound push start there (2.0 against 2.6 ms a step on recorded MuJoCo
# states, compiled). The barrier's start is the model's (FATROP_WARM_MU, else
# FATROP_WARM's), measured noise on, seeds 0-4 unless said:
# * the identified model 1e-3: at 1e-4 gen-11-006 tracked 82.9 against 71.6, with 55
#   retried warm solves against 42 (the default scenario the same, 53.1);
# * the Euler model 1e-4: the default scenario 44.8 against 46.1 (seeds 0-19; at 1e-3 two
#   sharp turns a lap took another local optimum than IPOPT's, 1e-2 and 1e-5 as 1e-4),
#   regression set 39.9 against 40.0 (136 retries against 159), held-out 33.7 both (87
#   against 98), 8 % fewer iterations a solve.
# A cold start keeps FATROP's defaults, with more iterations (FATROP_COLD_ITER: at 30,
# 3-7 IPOPT rescues a run there, at 100 none). Its tolerance is FATROP's own
# measure: at 1e-4 its plans cost 0.1-0.4 % more than IPOPT's at 1e-4 (the default tol),
# at 1e-6 0.03 % less (measured on the same states).
FATROP_WARM = {"mu_init": 1e-3, "bound_push": 1e-6}
FATROP_WARM_MU = {"euler": 1e-4}  # by PlantModel.name
FATROP_TOL = 1e-6
FATROP_COLD_ITER = 100
# FATROP's return flag after its iteration limit. A cold start's iterate there is usable
# when feasible (within 0.5 % of IPOPT's cost on the states where it stopped, measured);
# a warm start's is not (up to 5x the cost): it is retried cold.
FATROP_MAX_ITER = "1"


class StagewiseNlp:
    """:class:`CecProblem` ``pb``'s NLP in FATROP's stage order (see the module docstring):
    ``w``, ``p``, ``f``, ``g``, bounds, ``equality`` and FATROP's ``structure`` (``nx``,
    ``nu``, ``ng``, ``N``), and the index maps to and from the canonical order."""

    def __init__(self, pb: CecProblem, scenario: Scenario):
        self.problem, self.options = pb, pb.options
        T = pb.T
        lag, chord = pb.model.uses_previous_command, pb.path_points > 0
        nx = 3 + 2 * lag + 2 * chord
        sym = pb.symbols
        e0, ref, u_prev, offsets = sym["e0"], sym["ref"], sym["u_prev"], sym["offsets"]
        stages = {t: i for i, t in enumerate(pb.stages)}
        # A band that costs what the slack costs adds nothing but a tie between the two
        # (a continuum of optima, on which FATROP stalled, measured): it is left out.
        self.has_band = hb = pb.options.chance_penalty < pb.options.slack_penalty
        X = [ca.SX.sym(f"x{k}", nx) for k in range(T + 1)]
        Us = [ca.SX.sym(f"u{k}", 2 * (k < T) + (1 + hb) * (k in stages))
              for k in range(T + 1)]
        ctrl = [Us[k][:2] for k in range(T)]
        s = ca.vertcat(*[Us[t][2 * (t < T)] for t in pb.stages])
        band = (ca.vertcat(*[Us[t][-1] for t in pb.stages]) if hb else
                ca.DM.zeros(len(pb.stages)))
        errs = [X[k][:3] for k in range(T + 1)]
        cost_errs = [errs[0]] + [ca.vertcat(X[k][:2] + offsets[:, k - 1], X[k][2])
                                 for k in range(1, T + 1)]
        self.f = pb._cost(scenario, cost_errs, ca.horzcat(*ctrl), s, band)
        prev_at = 3 + 2 * lag  # where x_k keeps the previous position error
        inside = []  # chord points of the step ending at stage t (index t - 1)
        for t in range(1, T + 1):
            a = X[t][prev_at:prev_at + 2] + ref[:2, t - 1] if chord else None
            b = X[t][:2] + ref[:2, t]
            n = pb.path_points
            inside.append([a + (i / (n + 1)) * (b - a) for i in range(1, n + 1)])
        rows = pb._positions(scenario, errs, ref, inside, s + band)
        x0 = [e0] + ([u_prev] if lag else []) + ([ca.DM.zeros(2)] if chord else [])
        g, eq, ngs = self._stage_rows(scenario, X, Us, ctrl, ref, rows, ca.vertcat(*x0),
                                      stages, lag, chord)
        nxs, nus = [nx] * (T + 1), [Us[k].shape[0] for k in range(T + 1)]
        self.w = ca.vertcat(*[v for k in range(T + 1) for v in (X[k], Us[k])])
        self.p = pb.p
        self.g = ca.vertcat(*g)
        self.nw, self.ng = self.w.shape[0], self.g.shape[0]
        self.equality = eq
        self.structure = {"nx": nxs, "nu": nus, "ng": ngs, "N": T}
        self.nlp = {"x": self.w, "p": self.p, "f": self.f, "g": self.g}
        self._maps(pb, nx, lag, chord, stages)
        self._bounds(pb)

    def _stage_rows(self, scenario, X, Us, ctrl, ref, rows, x0, stages, lag, chord):
        """g in stage order: per stage the gap x_{k+1} − f_k(x_k, u_k), then (stage 0) the
        rows pinning x_0, then the stage's position rows; their equality flags and the
        number of non-gap rows per stage."""
        pb, T, nx = self.problem, self.problem.T, X[0].shape[0]
        npr = pb.n_per_stage
        g, eq, ngs = [], [], []
        for k in range(T + 1):
            path = []
            if k < T:  # the gap first
                prev = X[k][3:5] if lag else ca.DM.zeros(2)
                nxt = (pb.model.step(X[k][:3] + ref[:, k], ctrl[k], prev, pb.symbols["dt"])
                       - ref[:, k + 1])
                nxt = ca.vertcat(nxt, *([ctrl[k]] if lag else []), *([X[k][:2]] if chord else []))
                g.append(X[k + 1] - nxt)
                eq += [True] * nx
            if k == 0:
                path.append(X[0] - x0)
                eq += [True] * nx
            if k in stages:
                i = stages[k]
                path += rows[i * npr:(i + 1) * npr]
                eq += [False] * npr
            g += path
            ngs.append(int(sum(r.shape[0] for r in path)))
        return g, eq, ngs

    def _maps(self, pb: CecProblem, nx: int, lag: bool, chord: bool, stages: dict) -> None:
        """Index maps. ``_w_from``: for each stage-order variable, its source in the
        canonical ``w`` extended by ``[e0, u_prev, 0, 0]`` (a copy's source is what it
        copies); ``_w_back``: for each canonical variable, its stage-order position;
        ``_g_back``: for each canonical row, its stage-order row."""
        T, nu, n_dyn, npr = pb.T, pb.nu, pb.n_dyn, pb.n_per_stage
        ext_e0, ext_u, ext_zero = pb.nw, pb.nw + 3, pb.nw + 5
        s_at = nu + pb.ne
        w_from, w_back = [], np.zeros(pb.nw, int)
        g_back = np.zeros(pb.ng, int)
        row = 0
        for k in range(T + 1):
            e = [ext_e0 + j for j in range(3)] if k == 0 else [nu + 3 * (k - 1) + j
                                                                for j in range(3)]
            if k > 0:
                w_back[e] = len(w_from) + np.arange(3)
            src = list(e)
            if lag:
                src += [ext_u, ext_u + 1] if k == 0 else [2 * (k - 1), 2 * (k - 1) + 1]
            if chord:
                src += ([ext_zero, ext_zero + 1] if k == 0 else
                        [ext_e0, ext_e0 + 1] if k == 1 else
                        [nu + 3 * (k - 2), nu + 3 * (k - 2) + 1])
            w_from += src
            if k < T:
                w_back[[2 * k, 2 * k + 1]] = len(w_from) + np.arange(2)
                w_from += [2 * k, 2 * k + 1]
            if k in stages:
                i = stages[k]
                w_back[s_at + i] = len(w_from)
                w_from.append(s_at + i)
                if self.has_band:
                    w_back[s_at + pb.ns + i] = len(w_from)
                    w_from.append(s_at + pb.ns + i)
                else:
                    w_back[s_at + pb.ns + i] = -1  # none: zero (from_stages)
            if k < T:
                g_back[3 * k:3 * k + 3] = row + np.arange(3)
                row += nx
            if k == 0:
                row += nx
            if k in stages:
                i = stages[k]
                g_back[n_dyn + i * npr:n_dyn + (i + 1) * npr] = row + np.arange(npr)
                row += npr
        self._w_from = np.array(w_from)
        self._w_back, self._g_back = w_back, g_back
        self._primary = np.zeros(self.nw, bool)
        self._primary[w_back[w_back >= 0]] = True
        self._g_primary = np.zeros(self.ng, bool)
        self._g_primary[g_back] = True

    def _bounds(self, pb: CecProblem) -> None:
        """The canonical bounds carried to the stage order (copies unbounded)."""
        lbx = np.concatenate([pb.lbx, np.full(7, -np.inf)])[self._w_from]
        ubx = np.concatenate([pb.ubx, np.full(7, np.inf)])[self._w_from]
        lbx[~self._primary], ubx[~self._primary] = -np.inf, np.inf
        self.lbx, self.ubx = lbx, ubx
        self.lbg = np.zeros(self.ng)
        self.ubg = np.where(self.equality, 0.0, np.inf)

    def to_stages(self, w: np.ndarray, p: np.ndarray, lam_x: np.ndarray,
                  lam_g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A canonical primal-dual point in the stage order: copies take the values they
        copy, their multipliers (and those of the rows that pin ``x_0``) are zero."""
        e0 = p[:3]
        u_prev = p[3 + 3 * (self.problem.T + 1):5 + 3 * (self.problem.T + 1)]
        ws = np.concatenate([w, e0, u_prev, np.zeros(2)])[self._w_from]
        lx = np.zeros(self.nw)
        kept = self._w_back >= 0
        lx[self._w_back[kept]] = lam_x[kept]
        lg = np.zeros(self.ng)
        lg[self._g_back] = lam_g
        return ws, lx, lg

    def from_stages(self, w: np.ndarray, g: np.ndarray, lam_x: np.ndarray,
                    lam_g: np.ndarray) -> tuple[np.ndarray, ...]:
        """A stage-order point (with its constraint values) in the canonical order (a band
        left out is zero)."""
        back = self._w_back
        return (np.append(w, 0.0)[back], g[self._g_back], np.append(lam_x, 0.0)[back],
                lam_g[self._g_back])


__all__ = ["FATROP_COLD_ITER", "FATROP_MAX_ITER", "FATROP_TOL", "FATROP_WARM", "FATROP_WARM_MU",
           "StagewiseNlp"]
