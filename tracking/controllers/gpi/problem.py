"""The discretised stochastic tracking problem: grid, transitions and stage costs.

Everything is derived from the shared model (:func:`tracking.problem.dynamics.error_step`,
:func:`tracking.problem.dynamics.terminal_cost`,
:func:`tracking.problem.dynamics.control_cost`) and the scenario. Two facts of the error
dynamics make an exact Gaussian transition affordable:

* the next position error is the current one plus a shift that depends only on (t, eθ,
  v), and the next heading error the current one plus a shift that depends only on
  (t, eθ, ω) (checked against ``error_step`` when the problem is built);
* the noise is Gaussian with a diagonal covariance, so the expected interpolated value
  factors into one weight matrix per axis (see :mod:`tracking.controllers.gpi.grid`).

For a time slice t and heading node k, the expected next values for every position node
and every control are then two dense matrix products, ``Wx[t,k,v] · B[k,ω] · Wy[t,k,v]ᵀ``
with ``B[k,ω]`` the next value function blended over heading: policy improvement over
all controls costs BLAS products, never a Python loop over states. Policy evaluation uses
the current policy's sparse transition matrix only.

Leaving the grid: the probability that the next position error falls beyond the first or
last position node goes to an absorbing "far" state whose stage cost is ``far_cost`` per
step (value ``far_cost / (1 - γ)``); nothing is clipped back onto the grid edge.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from tracking.controllers.clearance import ClearancePolicy
from tracking.controllers.gpi.grid import (
    Grid,
    band_width,
    dense_from_band,
    dense_from_periodic,
    hat_gauss_band,
    hat_gauss_periodic,
    periodic_axis,
    stretched_axis,
)
from tracking.controllers.gpi.options import GRID_FIELDS, GPIOptions
from tracking.core.errors import UserError
from tracking.problem.dynamics import control_cost, error_step, terminal_cost
from tracking.problem.scenario import Scenario


def build_grid(scenario: Scenario, options: GPIOptions) -> Grid:
    """The grid for ``scenario``: time over the reference's period in steps (the whole run
    with a terminal cost when the reference does not repeat)."""
    period = scenario.reference.period_steps
    periodic = period is not None
    if periodic and scenario.cost.gamma >= 1.0:
        raise UserError("gpi: a periodic reference needs cost.gamma < 1 (the infinite-horizon "
                        f"discounted problem), got {scenario.cost.gamma}")
    xy = stretched_axis(options.xy_half_width, options.n_xy, options.xy_center_spacing)
    return Grid(
        x=xy, y=xy.copy(),
        theta=periodic_axis(options.n_theta, options.theta_center_spacing),
        v=np.linspace(*scenario.robot.v_range, options.n_v),
        w=np.linspace(*scenario.robot.w_range, options.n_w),
        period=int(period) if periodic else scenario.steps,
        periodic=periodic,
    )


def estimate_memory_bytes(grid: Grid, bx: int, by: int) -> int:
    """Bytes of the arrays the solve keeps: the dense per-axis weight matrices, the
    policy's sparse transition matrix (float64 value + int32 column per non-zero) and the
    value/policy arrays. Linear in the number of states for a fixed band, plus
    ``T·nθ·nv·(nx² + ny²)`` for the axis matrices."""
    T, nx, ny, nth = grid.shape
    nv = len(grid.v)
    axis = 8 * T * nth * nv * (nx * nx + ny * ny)
    sparse = 12 * grid.n_states * bx * by
    values = 8 * grid.n_states * 6
    return int(axis + sparse + values)


def problem_memory(scenario: Scenario, options: GPIOptions) -> tuple[Grid, int]:
    """The grid of ``scenario`` under ``options`` and its :func:`estimate_memory_bytes`,
    without building the problem."""
    g = build_grid(scenario, options)
    sigma = np.asarray(scenario.noise.sigma, dtype=float)
    bx = band_width(g.x, sigma[0], options.noise_band)
    by = band_width(g.y, sigma[1], options.noise_band)
    return g, estimate_memory_bytes(g, bx, by)


# The automatic grid, in this order: n_xy and n_theta by turns (2 nodes a step) down to 21
# and 16, then again by turns down to 11 and 10 (the control grid stays: it hardly enters
# the memory). Each step is taken only while the estimate is over
# AUTO_SHARE of gpi.max_memory_gb (the rest is for the process around the arrays: measured
# 0.1-0.2 GB over the estimate at 2 to 4 GB).
AUTO_SHARE = 0.9
GRID_REDUCTION = ((("n_xy", 21, 2), ("n_theta", 16, 2)), (("n_xy", 11, 2), ("n_theta", 10, 2)))


def grid_is_default(options: GPIOptions) -> bool:
    """Whether every key of :data:`GRID_FIELDS` is at its default (the grid may shrink)."""
    defaults = GPIOptions()
    return all(getattr(options, k) == getattr(defaults, k) for k in GRID_FIELDS)


def fit_grid(scenario: Scenario, options: GPIOptions) -> tuple[GPIOptions, str | None]:
    """The options to solve ``scenario`` with: ``options`` itself when its grid fits
    ``max_memory_gb`` or was set explicitly (a grid key off its default: :class:`Problem`
    then refuses it), else the first grid of :data:`GRID_REDUCTION` whose estimate is
    within :data:`AUTO_SHARE` of the limit, with one line
    saying so (None when nothing changed). When even the end of the reduction does not fit,
    ``options`` is returned unchanged and :class:`Problem` refuses it as before."""
    grid0, need0 = problem_memory(scenario, options)
    if need0 <= options.max_memory_gb * 1e9 or not grid_is_default(options):
        return options, None
    limit = AUTO_SHARE * options.max_memory_gb * 1e9
    opts, need = options, need0
    for stage in GRID_REDUCTION:
        while need > limit:
            moved = False
            for key, floor, step in stage:
                if need > limit and getattr(opts, key) - step >= floor:
                    opts = replace(opts, **{key: getattr(opts, key) - step})
                    need = problem_memory(scenario, opts)[1]
                    moved = True
            if not moved:
                break
    if need > limit:
        return options, None
    changed = ", ".join(f"{k}={getattr(opts, k)}" for k in ("n_xy", "n_theta")
                        if getattr(opts, k) != getattr(options, k))
    return opts, (f"gpi: the default grid ({grid0.describe()}) needs about {need0 / 1e9:.1f} "
                  f"GB, over gpi.max_memory_gb = {options.max_memory_gb}; solving on a "
                  f"reduced grid, {changed} (about {need / 1e9:.2f} GB)")


@dataclass
class PolicyMatrices:
    """The current policy's transitions, one sparse matrix per time slice from the states
    (i, j, k) of slice t to the heading-blended next values (k, a, ω, b), plus the
    policy's stage cost and probability of leaving the grid."""

    P: list[sp.csr_matrix]
    cost: np.ndarray  # (T, nx, ny, nθ)
    p_far: np.ndarray  # (T, nx, ny, nθ)


class Problem:
    """The discretised problem for one scenario and one set of solver options."""

    def __init__(self, scenario: Scenario, options: GPIOptions):
        self.scenario, self.options = scenario, options
        g = self.grid = build_grid(scenario, options)
        T, nx, ny, nth = g.shape
        sigma = np.asarray(scenario.noise.sigma, dtype=float)
        self.sigma = sigma
        self.gamma = float(scenario.cost.gamma)
        self.bx = band_width(g.x, sigma[0], options.noise_band)
        self.by = band_width(g.y, sigma[1], options.noise_band)
        self.bth = band_width(g.theta, sigma[2], options.noise_band, periodic=True)
        need = estimate_memory_bytes(g, self.bx, self.by)
        if need > options.max_memory_gb * 1e9:
            raise UserError(f"gpi: the grid ({g.describe()}) needs about {need / 1e9:.1f} GB, "
                            f"over gpi.max_memory_gb = {options.max_memory_gb}; use a coarser "
                            "grid or raise the limit")
        self.memory_estimate = need

        refs = scenario.reference.sample(np.arange(T + 1))
        self.refs = refs
        shift = self._shifts(refs)  # (T, nθ, nv, nw, 3)
        dxy = shift[:, :, :, 0, :2]  # (T, nθ, nv, 2)
        dth = shift[:, :, 0, :, 2]  # (T, nθ, nw)

        nb = options.noise_band
        self.sx, self.wx, self.ox = hat_gauss_band(
            g.x, g.x[None, None, None, :] + dxy[..., 0, None], sigma[0], self.bx, nb)
        self.sy, self.wy, self.oy = hat_gauss_band(
            g.y, g.y[None, None, None, :] + dxy[..., 1, None], sigma[1], self.by, nb)
        self.ith, self.wth = hat_gauss_periodic(
            g.theta, g.theta[None, :, None] + dth, sigma[2], self.bth, nb)
        # Dense forms of the same (banded) weights, for the all-controls products.
        self.Wx = dense_from_band(self.sx, self.wx, nx)  # (T, nθ, nv, nx, nx') [i, a]
        self.WyT = np.ascontiguousarray(
            np.swapaxes(dense_from_band(self.sy, self.wy, ny), -1, -2))  # [b, j]
        self.Wth = dense_from_periodic(self.ith, self.wth, nth)  # (T, nθ, nw, nθ')

        # Stage costs: state part (tracking cost + collision penalty) and control part.
        E = np.stack(np.meshgrid(g.x, g.y, g.theta, indexing="ij"), axis=-1)  # (nx,ny,nθ,3)
        c = scenario.cost
        self.tracking_cost = terminal_cost(E, c.Q_matrix, c.q, c.heading)  # (nx, ny, nθ)
        self.penalty = self._penalty(refs[:T])  # (T, nx, ny)
        self.state_cost = self.tracking_cost[None] + self.penalty[..., None]  # (T,nx,ny,nθ)
        U = np.stack(np.meshgrid(g.v, g.w, indexing="ij"), axis=-1)  # (nv, nw, 2)
        self.controls = U
        self.control_cost = control_cost(U, c.R_matrix)  # (nv, nw)
        self.terminal_value = self.tracking_cost.copy()  # finite horizon only
        self.far_value = self._far_values(T)  # (T + 1,): far value at slices 0..T

    # ------------------------------------------------------------------ building blocks

    def _shifts(self, refs: np.ndarray) -> np.ndarray:
        """error_step(e, u) - e at e = (0, 0, θ_k) for every slice, heading node and
        control; checks that it does not depend on the position error, and that the
        position part does not depend on ω nor the heading part on v."""
        g, dt = self.grid, self.scenario.dt
        T = g.period
        nth = len(g.theta)
        e0 = np.zeros((nth, 3))
        e0[:, 2] = g.theta
        u = self.controls_grid()
        ref = refs[:T, None, None, None, :]
        ref_next = refs[1:T + 1, None, None, None, :]
        e = e0[None, :, None, None, :]
        nxt = error_step(e, u[None, None], ref, ref_next, dt)
        shift = nxt - e
        # a second position error: the shift must be the same (translation invariance)
        e1 = e + np.array([0.37, -0.21, 0.0])
        shift1 = error_step(e1, u[None, None], ref, ref_next, dt) - e1
        ok = (np.allclose(shift1, shift, atol=1e-9)
              and np.allclose(shift[..., :2], shift[:, :, :, :1, :2], atol=1e-12)
              and np.allclose(shift[..., 2], shift[:, :, :1, :, 2], atol=1e-12))
        if not ok:  # pragma: no cover - guards the structure the solver relies on
            raise RuntimeError("error_step lost the structure the GPI solver relies on")
        return shift

    def controls_grid(self) -> np.ndarray:
        g = self.grid
        return np.stack(np.meshgrid(g.v, g.w, indexing="ij"), axis=-1)

    def _penalty(self, refs: np.ndarray) -> np.ndarray:
        """Collision/out-of-bounds penalty at the positions e + r_t: ``collision_penalty``
        at zero clearance or less (obstacles inflated by the robot radius), ramping
        linearly to 0 at ``margin`` clearance (:meth:`ClearancePolicy.penalty_share`)."""
        g, o = self.grid, self.options
        px = g.x[None, :, None] + refs[:, 0, None, None]
        py = g.y[None, None, :] + refs[:, 1, None, None]
        p = np.stack(np.broadcast_arrays(px, py), axis=-1)
        clear = self.scenario.arena.clearance(p, self.scenario.robot.radius)
        ramp = ClearancePolicy.from_options(self.scenario, gpi=o)
        return o.collision_penalty * ramp.penalty_share(clear)

    def _far_values(self, T: int) -> np.ndarray:
        """Value of the absorbing far state at slices 0..T: ``far_cost`` per step,
        discounted, forever (periodic) or until the end of the run (finite horizon)."""
        fc, gam = self.options.far_cost, self.gamma
        if self.grid.periodic:
            return np.full(T + 1, fc / (1.0 - gam))
        steps_left = T - np.arange(T + 1)  # stage costs left, then the terminal one
        if gam == 1.0:
            return fc * (steps_left + 1.0)
        return fc * (1.0 - gam ** (steps_left + 1)) / (1.0 - gam)

    # ------------------------------------------------------------------ Bellman pieces

    def next_slice(self, t: int) -> int | None:
        """The slice after ``t``, or None for the terminal cost."""
        T = self.grid.period
        if t + 1 < T:
            return t + 1
        return 0 if self.grid.periodic else None

    def next_values(self, V: np.ndarray, t: int) -> tuple[np.ndarray, float]:
        n = self.next_slice(t)
        Vn = self.terminal_value if n is None else V[n]
        return Vn, float(self.far_value[t + 1])

    def blend(self, t: int, Vn: np.ndarray) -> np.ndarray:
        """Next values blended over heading: B[k, a, ω, b] = Σ_c Wθ[t,k,ω,c] Vn[a,b,c]."""
        nx, ny, nth = Vn.shape
        nw = len(self.grid.w)
        B = self.Wth[t].reshape(nth * nw, nth) @ Vn.reshape(nx * ny, nth).T
        return np.ascontiguousarray(B.reshape(nth, nw, nx, ny).transpose(0, 2, 1, 3))

    def q_values(self, t: int, k: int, B: np.ndarray, vfar: float) -> np.ndarray:
        """Q(t, (i, j, k), (v, ω)) for every position node and control: shape
        (nx, ny, nv, nw)."""
        nx, ny = len(self.grid.x), len(self.grid.y)
        nv, nw = len(self.grid.v), len(self.grid.w)
        A = self.Wx[t, k].reshape(nv * nx, nx) @ B[k].reshape(nx, nw * ny)
        R = (A.reshape(nv, nx * nw, ny) @ self.WyT[t, k]).reshape(nv, nx, nw, ny)
        stay = (1.0 - self.ox[t, k])[:, :, None] * (1.0 - self.oy[t, k])[:, None, :]  # v,i,j
        EV = R.transpose(1, 3, 0, 2) + ((1.0 - stay) * vfar).transpose(1, 2, 0)[..., None]
        return (self.state_cost[t, :, :, k, None, None] + self.control_cost
                + self.gamma * EV)

    def improve_slice(self, t: int, Vn: np.ndarray, vfar: float) -> tuple[np.ndarray, np.ndarray]:
        """Greedy value and control index (v·nω + ω) of every state of slice ``t``."""
        nx, ny, nth = Vn.shape
        B = self.blend(t, Vn)
        value = np.empty((nx, ny, nth))
        policy = np.empty((nx, ny, nth), dtype=np.int16)
        for k in range(nth):
            Q = self.q_values(t, k, B, vfar).reshape(nx, ny, -1)
            a = Q.argmin(axis=-1)
            policy[:, :, k] = a
            value[:, :, k] = np.take_along_axis(Q, a[..., None], axis=-1)[..., 0]
        return value, policy

    # ------------------------------------------------------------------ the policy's matrix

    def policy_matrices(self, policy: np.ndarray) -> PolicyMatrices:
        """The sparse transitions of ``policy`` (T, nx, ny, nθ) of control indices."""
        g = self.grid
        T, nx, ny, nth = g.shape
        nw = len(g.w)
        bx, by = self.bx, self.by
        ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nth), indexing="ij")
        ii, jj, kk = ii.ravel(), jj.ravel(), kk.ravel()
        n_rows = ii.size
        indptr = np.arange(n_rows + 1, dtype=np.int64) * (bx * by)
        n_cols = nth * nx * nw * ny
        ab = np.arange(bx)[:, None] * (nw * ny) + np.arange(by)[None, :]  # (bx, by)
        mats, cost, p_far = [], np.empty(g.shape), np.empty(g.shape)
        for t in range(T):
            a = policy[t].ravel().astype(np.int64)
            v, w = a // nw, a % nw
            sx = self.sx[t, kk, v, ii]
            sy = self.sy[t, kk, v, jj]
            base = ((kk * nx + sx) * nw + w) * ny + sy
            cols = (base[:, None, None] + ab[None]).reshape(-1).astype(np.int32)
            vals = (self.wx[t, kk, v, ii][:, :, None] * self.wy[t, kk, v, jj][:, None, :])
            mats.append(sp.csr_matrix((vals.reshape(-1), cols, indptr),
                                      shape=(n_rows, n_cols)))
            stay = (1.0 - self.ox[t, kk, v, ii]) * (1.0 - self.oy[t, kk, v, jj])
            p_far[t] = (1.0 - stay).reshape(nx, ny, nth)
            cost[t] = (self.state_cost[t].ravel() + self.control_cost[v, w]).reshape(nx, ny, nth)
        return PolicyMatrices(mats, cost, p_far)

    def evaluate_slice(self, t: int, Vn: np.ndarray, vfar: float,
                       pm: PolicyMatrices) -> np.ndarray:
        """One Bellman backup of slice ``t`` under the policy of ``pm``."""
        B = self.blend(t, Vn)
        ev = pm.P[t] @ B.reshape(-1)
        return pm.cost[t] + self.gamma * (ev.reshape(Vn.shape) + pm.p_far[t] * vfar)

    def transition_matrix(self, policy: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """The full state-to-state transition matrix of ``policy`` on a periodic grid, the
        far state last (absorbing), and the stage-cost vector: for checks on tiny grids
        (the solver never forms it)."""
        if not self.grid.periodic:
            raise ValueError("transition_matrix is defined for periodic grids only")
        pm = self.policy_matrices(policy)
        g = self.grid
        T, nx, ny, nth = g.shape
        S = nx * ny * nth
        nw = len(g.w)
        # blend: (k, a, ω, b) <- (a, b, c)
        blocks = []
        for t in range(T):
            Bt = np.zeros((nth, nx, nw, ny, nx, ny, nth))
            for a in range(nx):
                for b in range(ny):
                    Bt[:, a, :, b, a, b, :] = self.Wth[t]
            Bt = sp.csr_matrix(Bt.reshape(nth * nx * nw * ny, S))
            blocks.append(pm.P[t] @ Bt)
        N = T * S
        rows = []
        for t in range(T):
            n = self.next_slice(t)
            row = [None] * T
            row[n] = blocks[t]
            rows.append(row + [sp.csr_matrix(pm.p_far[t].reshape(-1, 1))])
        top = sp.bmat(rows, format="csr")
        far = sp.csr_matrix(([1.0], ([0], [N])), shape=(1, N + 1))
        P = sp.vstack([top, far], format="csr")
        c = np.append(pm.cost.reshape(-1), self.options.far_cost)
        return P, c


def describe_problem(problem: Problem) -> str:
    g = problem.grid
    return (f"{g.describe()}; noise band {problem.bx} x {problem.by} x {problem.bth} nodes; "
            f"estimated memory {problem.memory_estimate / 1e9:.2f} GB")


__all__ = ["GRID_REDUCTION", "Problem", "PolicyMatrices", "build_grid", "describe_problem",
           "estimate_memory_bytes", "fit_grid", "grid_is_default", "problem_memory"]
