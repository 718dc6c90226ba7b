"""The world-frame grid that the safety filter's computed safe sets live on, and each
node's one-period successors under the construction's controls, shared by the robust
viability kernel (:mod:`tracking.controllers.kernel`) and the safe-probability set
(:mod:`tracking.controllers.safe_probability`).

Cells of ``spec.cell`` metres in x and y over the arena and ``spec.headings`` cells in θ
(periodic); for a plant model whose step depends on the previous command, a fourth axis of
``prev_v`` × ``prev_w`` nodes of that command, which are then also the controls, so the
transitions between nodes are exact. Displacements do not depend on the position, so per
(heading, previous command, control) one displacement serves every node: a shift of the
arrays. K₀, the free set, is the nodes whose whole cell keeps the footprint plus
``spec.margin`` clear.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tracking.controllers.safety import chord_sag
from tracking.plants.prediction import PlantModel
from tracking.problem.scenario import Scenario

# The prediction model's one-step error bound against its plant (position per axis [m],
# heading [rad]). The Euler step is the kinematic plant exactly. The identified model's
# worst one-step error against MuJoCo (noise off, 840 steps: 600 of fresh excitation,
# seed 123, and the replayed closed-loop CEC run) is 4.3 mm and 15.3 mrad; `tracking bench
# model` reports their RMS (1.75 mm, 2.78 mrad). Bounds taken with a margin above that.
MODEL_ERROR = {"euler": (0.0, 0.0), "identified": (0.006, 0.02)}
OTHER_MODEL_ERROR = (0.05, 0.1)  # a model of unknown accuracy (the arc): a crude bound
LAG_SAFETY = 1.1  # the measured lag error (a sampled maximum) grown by this factor



class GridAxes:
    """The cell sizes of a set on the grid (its ``x``, ``y`` and ``theta`` axes)."""

    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray

    @property
    def hx(self) -> float:
        return float(self.x[1] - self.x[0])

    @property
    def hy(self) -> float:
        return float(self.y[1] - self.y[0])

    @property
    def htheta(self) -> float:
        return 2.0 * math.pi / len(self.theta)

    def cell_index(self, x: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The (unclipped) cell of each pose (..., 3): indices in x, y, θ (θ wrapped)."""
        x = np.asarray(x, dtype=float)
        i = np.rint((x[..., 0] - self.x[0]) / self.hx).astype(int)
        j = np.rint((x[..., 1] - self.y[0]) / self.hy).astype(int)
        t = np.rint((x[..., 2] + math.pi) / self.htheta).astype(int) % len(self.theta)
        return i, j, t

    def lookup(self, table: np.ndarray, x: Any, p: Any, fill: Any) -> np.ndarray:
        """``table[p, θ, x, y]`` (a (np, nθ, nx, ny) array on this grid) at the nearest node
        of each pose ``x`` (..., 3), previous-command cells ``p``; ``fill`` off the grid."""
        i, j, t = self.cell_index(x)
        p = np.broadcast_to(np.asarray(p, dtype=int), i.shape)
        inside = (i >= 0) & (i < len(self.x)) & (j >= 0) & (j < len(self.y))
        out = np.full(i.shape, fill, dtype=np.result_type(table.dtype, np.asarray(fill)))
        out[inside] = table[p[inside], t[inside], i[inside], j[inside]]
        return out


def read_set_file(path: Any, fmt: str, version: int) -> tuple[dict, tuple, tuple[int, int]]:
    """A set file's arrays, checked for its format and version, with its axes (x, y, θ,
    previous commands, as floats) and previous-command shape; ValueError, KeyError or an
    I/O error when it is not one."""
    with np.load(path, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    if str(a["format"]) != fmt or int(a["version"]) != version:
        raise ValueError("format or version")
    axes = tuple(a[k].astype(float) for k in ("x", "y", "theta", "prev"))
    return a, axes, tuple(int(s) for s in a["prev_shape"])  # type: ignore[return-value]


def model_error(model: PlantModel) -> tuple[float, float]:
    """The one-step error bound (position per axis, heading) of ``model`` (MODEL_ERROR)."""
    return MODEL_ERROR.get(model.name, OTHER_MODEL_ERROR)


def prev_cell(prev: np.ndarray, shape: tuple[int, int], u_prev: Any) -> np.ndarray:
    """The cell of each previous command (..., 2) among the nodes ``prev`` (a ``shape``
    grid, v major): the nearest node."""
    pv, pw = shape
    u = np.asarray(u_prev, dtype=float)
    lo, hi = prev[0], prev[-1]
    span = np.where(hi > lo, hi - lo, 1.0)
    iv = np.clip(np.rint((u[..., 0] - lo[0]) / span[0] * (pv - 1)), 0, pv - 1)
    iw = np.clip(np.rint((u[..., 1] - lo[1]) / span[1] * (pw - 1)), 0, pw - 1)
    return (iv * pw + iw).astype(int)



def prev_cell_one(prev: np.ndarray, shape: tuple[int, int], u_prev: Any) -> int:
    """:func:`prev_cell` of one command (2,), in plain arithmetic (the same rounding)."""
    pv, pw = shape
    lo_v, lo_w = float(prev[0, 0]), float(prev[0, 1])
    hi_v, hi_w = float(prev[-1, 0]), float(prev[-1, 1])
    span_v = hi_v - lo_v if hi_v > lo_v else 1.0
    span_w = hi_w - lo_w if hi_w > lo_w else 1.0
    iv = min(max(round((float(u_prev[0]) - lo_v) / span_v * (pv - 1)), 0), pv - 1)
    iw = min(max(round((float(u_prev[1]) - lo_w) / span_w * (pw - 1)), 0), pw - 1)
    return iv * pw + iw


def axis(lo: float, hi: float, cell: float) -> np.ndarray:
    n = max(2, int(math.ceil((hi - lo) / cell - 1e-9)) + 1)
    return np.linspace(lo, hi, n)


def prev_nodes(scenario: Scenario, model: PlantModel, spec: Any):
    lo, hi = scenario.robot.u_min, scenario.robot.u_max
    if not model.uses_previous_command:
        return np.clip(np.zeros((1, 2)), lo, hi), (1, 1)
    v = np.linspace(lo[0], hi[0], spec.prev_v)
    w = np.linspace(lo[1], hi[1], spec.prev_w)
    return np.stack(np.meshgrid(v, w, indexing="ij"), -1).reshape(-1, 2), (spec.prev_v,
                                                                           spec.prev_w)


def control_grid(scenario: Scenario, spec: Any) -> np.ndarray:
    """The construction's controls: ``n_v`` × ``n_w`` evenly over the control box."""
    lo, hi = scenario.robot.u_min, scenario.robot.u_max
    v = np.linspace(lo[0], hi[0], spec.n_v)
    w = np.linspace(lo[1], hi[1], spec.n_w)
    return np.stack(np.meshgrid(v, w, indexing="ij"), -1).reshape(-1, 2)


def poses(model: PlantModel, x0: np.ndarray, U: np.ndarray, P: np.ndarray, dt: float,
          n: int) -> np.ndarray:
    """Poses (..., n, 3) along one period from ``x0`` under U after P (broadcast)."""
    shape = np.broadcast_shapes(x0.shape[:-1], U.shape[:-1], P.shape[:-1])
    x0, U, P = (np.broadcast_to(a, shape + (a.shape[-1],)) for a in (x0, U, P))
    return np.stack(model.path(x0, U, P, dt, n), axis=-2)


def lag_error(model: PlantModel, U: np.ndarray, prev: np.ndarray, half: np.ndarray,
              dt: float, n: int, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """The largest change of the path's poses (position, heading) when the previous command
    moves within ``half`` of its node (a 5 × 5 grid of the cell, kept in the box), over the
    controls ``U`` and nodes ``prev``; (0, 0) for a memoryless model."""
    if not model.uses_previous_command:
        return 0.0, 0.0
    offs = np.stack(np.meshgrid(np.linspace(-1, 1, 5), np.linspace(-1, 1, 5),
                                indexing="ij"), -1).reshape(-1, 2) * half
    moved = np.clip(prev[:, None, :] + offs[None], lo, hi)  # (np, 25, 2)
    x0 = np.zeros(3)
    ref = poses(model, x0, U[:, None, :], prev[None, :, :], dt, n)  # (nu, np, n, 3)
    var = poses(model, x0, U[:, None, None, :], moved[None], dt, n)  # (nu, np, 25, n, 3)
    d = var - ref[:, :, None]
    pos = float(np.max(np.hypot(d[..., 0], d[..., 1])))
    return LAG_SAFETY * pos, LAG_SAFETY * float(np.max(np.abs(d[..., 2])))


def _overlap(d: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """For a box of half-width ``r`` about ``d`` (both in cells, from a node): the first
    cell it touches and the number of cells (a cell is the points nearest its node)."""
    lo = np.ceil(d - r - 0.5 + 1e-9)
    hi = np.floor(d + r + 0.5 - 1e-9)
    return lo.astype(int), (hi - lo + 1).astype(int)


@dataclass
class Setup:
    """The pieces of one construction on the grid (the robust kernel's and the
    probability's): axes, controls, the successors of each node and control, the free set."""

    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    prev: np.ndarray
    prev_shape: tuple[int, int]
    U: np.ndarray
    # per box ([exact previous command, lagged]): (nθ, np, nu, 3) first cell touched by the
    # successor box in (x, y, θ) and (nθ, np, nu, 3) its length in cells
    first: list
    length: list
    keys: list  # per box: the distinct lengths (Lx, Ly, Lt), sorted
    lid: list  # per box: (nθ, np, nu) index of each length in keys
    shift: np.ndarray  # (nθ, np, nu, 3) nearest-node shift of the successor (x, y, θ)
    mids: np.ndarray | None  # (nθ, np, nu, s, 2) nearest-node shifts of path samples
    next_prev: np.ndarray  # (nu,) previous-command cell after each control
    box: tuple[float, float, float]
    free: np.ndarray  # (nx, ny) nodes whose cell is clear of everything: K₀
    path_free: np.ndarray | None  # (nx, ny) nodes a path sample may be nearest to
    lag: tuple[float, float]


def setup(scenario: Scenario, model: PlantModel, spec: Any) -> Setup:
    xmin, xmax, ymin, ymax = scenario.arena.bounds
    x, y = axis(xmin, xmax, spec.cell), axis(ymin, ymax, spec.cell)
    hx, hy, ht = x[1] - x[0], y[1] - y[0], 2.0 * math.pi / spec.headings
    theta = -math.pi + ht * np.arange(spec.headings)
    prev, prev_shape = prev_nodes(scenario, model, spec)
    # a lagged model's controls are the previous-command nodes: its transitions between
    # nodes are exact, and the lag of an off-node command is one step's extra spread
    U = prev if model.uses_previous_command else control_grid(scenario, spec)
    lo, hi = scenario.robot.u_min, scenario.robot.u_max
    n = spec.path_samples if model.swept else 1
    x0 = np.stack([np.zeros_like(theta), np.zeros_like(theta), theta], -1)
    P = poses(model, x0[:, None, None, :], U[None, None], prev[None, :, None, :],
              scenario.dt, n)
    steps = np.array([max(s - 1, 1) for s in prev_shape], dtype=float)
    half = np.where(prev[-1] > prev[0], 0.5 * (prev[-1] - prev[0]) / steps, 0.0)
    lag = lag_error(model, U, prev, half, scenario.dt, n, lo, hi)
    e_pos, e_th = model_error(model)
    sigma = scenario.noise.sigma
    box = (spec.k * sigma[0] + e_pos, spec.k * sigma[1] + e_pos, spec.k * sigma[2] + e_th)
    end = np.stack([P[..., -1, 0] / hx, P[..., -1, 1] / hy,
                    wrap(P[..., -1, 2] - theta[:, None, None]) / ht], -1)
    first, length, keys, lid = [], [], [], []
    for lag_pos, lag_th in ((0.0, 0.0), lag):
        parts = [_overlap(end[..., a], r / h) for a, (r, h) in
                 enumerate(((box[0] + lag_pos, hx), (box[1] + lag_pos, hy),
                            (box[2] + lag_th, ht)))]
        first.append(np.stack([q[0] for q in parts], -1))
        length.append(np.stack([q[1] for q in parts], -1))
        keys.append(sorted({tuple(int(v) for v in q) for q in length[-1].reshape(-1, 3)}))
        where = {L: n for n, L in enumerate(keys[-1])}
        lid.append(np.array([where[tuple(int(v) for v in q)] for q in
                             length[-1].reshape(-1, 3)]).reshape(length[-1].shape[:-1]))
    X, Y = np.meshgrid(x, y, indexing="ij")
    clear = scenario.arena.clearance(np.stack([X, Y], -1), scenario.robot.radius + spec.margin)
    cell = 0.5 * math.hypot(hx, hy)  # the farthest a point of a cell is from its node
    free = clear >= cell
    mids = path_free = None
    if n > 1:
        mids = np.stack([np.rint(P[..., :-1, 0] / hx), np.rint(P[..., :-1, 1] / hy)],
                        -1).astype(int)
        dmax = float(np.max(np.hypot(P[..., 0], P[..., 1])))
        path_free = clear >= cell + e_pos + lag[0] + chord_sag(scenario, dmax / n)
    return Setup(x, y, theta, prev, prev_shape, U, first, length, keys, lid,
                 np.rint(end).astype(int), mids,
                  prev_cell(prev, prev_shape, U), box, free, path_free, lag)


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


__all__ = ["GridAxes", "LAG_SAFETY", "MODEL_ERROR", "Setup", "axis", "control_grid",
           "lag_error", "model_error", "prev_cell", "prev_nodes", "read_set_file", "setup",
           "wrap"]
