"""CEC's terminal cost from GPI's value function: the global cost-to-go.

CEC plans ``horizon`` steps; beyond them the report's CEC charges the Euclidean error of
the last predicted state, which knows nothing of the obstacles the robot must go around
or of the turn it must make next. GPI (:mod:`tracking.controllers.gpi`) solves the whole
stochastic problem on a grid of (time, error) and its value V_t(e) is the expected
discounted cost from error e at time slice t, obstacles, walls and noise included. With
``cec.cost_to_go = gpi`` CEC's objective is the Bellman form of the same problem,

    Σ_{t<T} γ^t ℓ(e_t, u_t) + γ^T · V_{k+T}(e_T),

V of GPI's grid at the slice of step k + T, as a local quadratic model around the warm
start's terminal error whose coefficients are parameters of the NLP (:class:`ValueTable`).
The policy comes from GPI's cache (solved once per scenario and plant, as
``--controller gpi`` would, with GPI's default options).

Measured against the Euclidean terminal cost (kinematic plant, 16 generated scenarios of
five families and the default, seeds 0-3): mean tracking_error 60.5 against 53.5, so it
is not the default (README "Cost-to-go").
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.interpolate import interpn

from tracking.controllers.gpi import GPIOptions, obtain_policy
from tracking.controllers.gpi.policy_file import PolicyData
from tracking.problem.scenario import Scenario

# The stencil of the local fit: 3 points per axis, these far apart [m, m, rad].
STENCIL = (0.1, 0.1, 0.2)
MIN_CURVATURE = 1e-3  # the fitted Hessian's eigenvalues are clipped to at least this


def _design() -> tuple[np.ndarray, np.ndarray]:
    """The stencil's offsets (27, 3) and the least-squares map (10, 27) from the values
    there to a quadratic's coefficients [c, g (3), H (xx, yy, θθ, xy, xθ, yθ)]."""
    axes = [np.array([-h, 0.0, h]) for h in STENCIL]
    d = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    x, y, t = d.T
    A = np.stack([np.ones(len(d)), x, y, t, x * x / 2, y * y / 2, t * t / 2,
                  x * y, x * t, y * t], axis=1)
    return d, np.linalg.pinv(A)


class ValueTable:
    """GPI's values of one scenario, and their local quadratic model at a point.

    The NLP's terminal cost is γ^T·(c + gᵀδ + ½δᵀHδ), δ = e_T − ē: the quadratic fitted
    by least squares to V (interpolated linearly on GPI's grid) at a 3×3×3 stencil
    around ē, the terminal error of the warm start, with H's eigenvalues clipped to at
    least ``MIN_CURVATURE``. A linear interpolant in the NLP itself gives a piecewise-
    linear cost that stalled SQP and IPOPT at their iteration limits (measured: the
    default scenario's tracking_error 862 against 44); the fit is smooth and convex, and
    refitted at every step where the plan moved."""

    N_PARAMS = 16  # ē (3), c, g (3), H (3x3)

    def __init__(self, data: PolicyData):
        g = data.grid
        self.period, self.periodic = int(g.period), bool(g.periodic)
        values = np.asarray(data.values, float)
        # One more slice after the last: slice 0 again (periodic) or the terminal value.
        last = values[:1] if self.periodic else np.asarray(data.terminal_value, float)[None]
        table = np.concatenate([values, last], axis=0)
        self.table = np.concatenate([table, table[..., :1]], axis=-1)  # θ closed over 2π
        self.theta0 = float(g.theta[0])
        self.axes = (np.asarray(g.x, float), np.asarray(g.y, float),
                     np.append(g.theta, g.theta[0] + 2 * np.pi))
        self.far = np.append(np.asarray(data.far_value, float), data.far_value[-1])
        self.stencil, self.fit_map = _design()

    def slice(self, k: int) -> int:
        """The table's slice for step ``k``."""
        if self.periodic:
            return int(k % self.period)
        return int(min(k, self.period))

    def values(self, k: int, e: np.ndarray) -> np.ndarray:
        """V at the slice of step ``k`` for errors ``e`` (n, 3), linearly interpolated;
        off the grid's position range the far value."""
        th = np.mod(e[:, 2] - self.theta0, 2 * np.pi) + self.theta0
        pts = np.column_stack([e[:, 0], e[:, 1], th])
        t = self.slice(k)
        out = interpn(self.axes, self.table[t], pts, bounds_error=False, fill_value=np.nan)
        return np.where(np.isfinite(out), out, self.far[t])

    def model(self, k: int, e_bar: np.ndarray) -> np.ndarray:
        """The NLP's parameters [ē, c, g, H] of the quadratic model at ``e_bar`` (3,)."""
        v = self.values(k, e_bar[None, :] + self.stencil)
        coef = self.fit_map @ v
        c, g = coef[0], coef[1:4]
        hxx, hyy, htt, hxy, hxt, hyt = coef[4:]
        H = np.array([[hxx, hxy, hxt], [hxy, hyy, hyt], [hxt, hyt, htt]])
        lam, Qm = np.linalg.eigh(H)
        H = (Qm * np.maximum(lam, MIN_CURVATURE)) @ Qm.T
        return np.concatenate([e_bar, [c], g, H.ravel()])

    @staticmethod
    def cost(params: ca.SX, e: ca.SX) -> ca.SX:
        """The quadratic model with parameters ``params`` (:meth:`model`) at ``e``."""
        d = e - params[0:3]
        H = ca.reshape(params[7:16], 3, 3)
        return params[3] + ca.dot(params[4:7], d) + 0.5 * ca.dot(d, ca.mtimes(H, d))


_CACHE: dict[str, ValueTable] = {}
_CACHE_SIZE = 4


def value_table_for(scenario: Scenario) -> ValueTable:
    """GPI's value table for ``scenario`` (the plant's realisation of it), from GPI's policy
    cache or solved now; kept for the process."""
    key = scenario.fingerprint()
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        data, _, _ = obtain_policy(scenario, GPIOptions())
        _CACHE[key] = ValueTable(data)
    return _CACHE[key]
