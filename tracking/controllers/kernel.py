"""A robust viability kernel on a world-frame grid: the states from which some admissible
control keeps the robot clear for every disturbance in a box, whatever comes after.

**The grid.** Cells of ``cell`` metres in x and y over the arena and ``headings`` cells in θ
(periodic); for a plant model whose step depends on the previous command
(``uses_previous_command``: MuJoCo's identified model, whose wheels lag), a fourth axis of
``prev_v`` × ``prev_w`` nodes of that command (the actuators' state). A cell is the points
nearest its node; "a box lies in the kernel" means every cell it touches is a kernel cell.

**The disturbance box.** One period of the plant is ``x⁺ = F(x, u, u_prev) + w`` with
``|w_i| ≤ k·σ_i + e_i``: the scenario's noise σ (k = ``safety.k``) and the prediction
model's one-step error bound e against the plant (:data:`MODEL_ERROR`). The probability
that one period's noise leaves the box is :func:`leave_probability` (k).

**The iteration** (backward reachability to a fixed point). K₀ is the nodes whose whole
cell keeps ``radius + margin`` from obstacles and walls. A node of K_j stays in K_{j+1}
when some control of the grid sends the disturbance box about its successor into K_j (and,
on a plant whose body moves continuously, keeps ``path_samples`` poses of the swept path
clear, with the chord sag between them). A lagged model's controls are its
previous-command nodes, so its transitions between nodes are exact; its *entry set* is one
more backward step in which the previous command lies anywhere in its cell (the step's
change over the cell, :func:`lag_error`, widens the box): where an off-node command may
land. Displacements do not depend on the position, so a step is, per (heading, previous
command, control), a box test by running minima of the boolean array and an integer shift.
A slice's controls are tried in the order of how many of its nodes each settled in the
last step, on the whole slice while many nodes are pending and then on those nodes alone,
all at once (:func:`_sweep`). Every step shrinks K; the iteration stops when nothing
changes.

Under the disturbance bound, from a kernel node some control of the grid keeps the next
state's box inside the kernel; between nodes this is a grid approximation (the grid's
resolution is the filter's extra margin). A noise draw beyond k·σ, or a plant that departs
from the model by more than e, is outside the promise (see docs/safety.md).

Kernels are cached under ``$XDG_CACHE_HOME/tracking/kernel`` by :func:`kernel_key`: the
scenario's arena, footprint, control box, period and noise, the model's fingerprint, the
grid and the format's version.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
import zipfile
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from tracking.controllers.safety import chord_sag
from tracking.core.errors import UserError
from tracking.core.files import atomic_output
from tracking.plants.prediction import PlantModel
from tracking.problem.scenario import Scenario

FORMAT = "tracking-safety-kernel"
VERSION = 1
# The prediction model's one-step error bound against its plant (position per axis [m],
# heading [rad]). The Euler step is the kinematic plant exactly. The identified model's
# worst one-step error against MuJoCo (noise off, 840 steps: 600 of fresh excitation,
# seed 123, and the replayed closed-loop CEC run) is 4.3 mm and 15.3 mrad; `tracking bench
# model` reports their RMS (1.75 mm, 2.78 mrad). Bounds taken with a margin above that.
MODEL_ERROR = {"euler": (0.0, 0.0), "identified": (0.006, 0.02)}
OTHER_MODEL_ERROR = (0.05, 0.1)  # a model of unknown accuracy (the arc): a crude bound
LAG_SAFETY = 1.1  # the measured lag error (a sampled maximum) grown by this factor


@dataclass(frozen=True)
class KernelSpec:
    """What a kernel is computed with (all of it is in the cache key)."""

    k: float = 3.0  # the disturbance box: ±k·σ plus the model's error bound
    margin: float = 0.0  # [m] clearance kept beyond the footprint
    cell: float = 0.05  # [m] cell size in x and y (at most; the arena is divided evenly)
    headings: int = 64  # cells in θ
    n_v: int = 6  # control grid of the construction
    n_w: int = 11
    prev_v: int = 5  # previous-command cells of a lagged model
    prev_w: int = 5
    path_samples: int = 4  # poses inside a period checked on a swept plant


def leave_probability(k: float, axes: int = 3) -> float:
    """The one-period probability that Gaussian noise leaves the box ±k·σ on ``axes``
    independent axes: 1 − (2Φ(k) − 1)^axes (0.0081 at k = 3)."""
    inside = 2.0 * NormalDist().cdf(k) - 1.0
    return 1.0 - inside ** axes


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


@dataclass(eq=False)
class Kernel:
    """A computed kernel: its axes, its cells, how it was made."""

    x: np.ndarray  # (nx,) cell centres
    y: np.ndarray  # (ny,)
    theta: np.ndarray  # (nθ,) from -π, spacing 2π/nθ
    prev: np.ndarray  # (np, 2) previous-command nodes (one node, unused, when memoryless)
    prev_shape: tuple[int, int]  # (prev_v, prev_w), (1, 1) when memoryless
    viable: np.ndarray  # (np, nθ, nx, ny) bool: the kernel
    entry: np.ndarray  # (np, nθ, nx, ny) bool: where an off-node previous command may
    # enter (a lagged model's kernel plus the lag spread of one step; the kernel otherwise)
    box: tuple[float, float, float]  # the disturbance box half-widths (x, y, θ)
    key: str
    info: dict[str, Any]

    @property
    def hx(self) -> float:
        return float(self.x[1] - self.x[0])

    @property
    def hy(self) -> float:
        return float(self.y[1] - self.y[0])

    @property
    def htheta(self) -> float:
        return 2.0 * math.pi / len(self.theta)

    def prev_index(self, u_prev: Any) -> np.ndarray:
        """The previous-command cell of each command (..., 2): the nearest node."""
        return prev_cell(self.prev, self.prev_shape, u_prev)

    def cell_index(self, x: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The (unclipped) cell of each pose (..., 3): indices in x, y, θ (θ wrapped)."""
        x = np.asarray(x, dtype=float)
        i = np.rint((x[..., 0] - self.x[0]) / self.hx).astype(int)
        j = np.rint((x[..., 1] - self.y[0]) / self.hy).astype(int)
        t = np.rint((x[..., 2] + math.pi) / self.htheta).astype(int) % len(self.theta)
        return i, j, t

    def contains(self, x: Any, u_prev: Any) -> np.ndarray:
        """True where the state (pose ``x`` (..., 3), previous command ``u_prev``) lies in a
        kernel cell."""
        i, j, t = self.cell_index(x)
        p = np.broadcast_to(self.prev_index(u_prev), i.shape)
        nx, ny = len(self.x), len(self.y)
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        out = np.zeros(i.shape, dtype=bool)
        out[inside] = self.viable[p[inside], t[inside], i[inside], j[inside]]
        return out

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = dict(format=np.array(FORMAT), version=np.array(VERSION),
                      key=np.array(self.key), info=np.array(json.dumps(self.info)),
                      x=self.x, y=self.y, theta=self.theta, prev=self.prev,
                      prev_shape=np.array(self.prev_shape), box=np.array(self.box),
                      viable=np.packbits(self.viable, axis=-1),
                      entry=np.packbits(self.entry, axis=-1),
                      ny=np.array(len(self.y)))
        with atomic_output(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Kernel:
        """A kernel file, checked; any defect is a one-line :class:`UserError`."""
        path = Path(path)
        what = f"{path}: not a readable safety kernel file"
        try:
            with np.load(path, allow_pickle=False) as z:
                a = {k: z[k] for k in z.files}
            if str(a["format"]) != FORMAT or int(a["version"]) != VERSION:
                raise ValueError("format or version")
            x, y, theta, prev = (a[k].astype(float) for k in ("x", "y", "theta", "prev"))
            shape = tuple(int(s) for s in a["prev_shape"])
            viable, entry = (np.unpackbits(a[k], axis=-1, count=int(a["ny"])).astype(bool)
                             for k in ("viable", "entry"))
            want = (len(prev), len(theta), len(x), len(y))
            if viable.shape != want or entry.shape != want or shape[0] * shape[1] != len(prev):
                raise ValueError(f"cells of shape {viable.shape}")
            box = tuple(float(b) for b in a["box"])
            return cls(x, y, theta, prev, shape, viable, entry, box,  # type: ignore[arg-type]
                       str(a["key"]), json.loads(str(a["info"])))
        except (OSError, ValueError, EOFError, KeyError, TypeError, zipfile.BadZipFile,
                zlib.error) as exc:
            raise UserError(f"{what} ({type(exc).__name__}: {exc})") from None


# ---------------------------------------------------------------------- construction


def kernel_key(scenario: Scenario, model: PlantModel, spec: KernelSpec) -> str:
    """What the kernel depends on, hashed: the arena, footprint, control box, period and
    noise of ``scenario`` (not its reference or cost), the model, the spec, the version."""
    r = scenario.robot
    d = {"arena": [list(scenario.arena.bounds), [list(o) for o in scenario.arena.obstacles]],
         "radius": r.radius, "v": list(r.v_range), "w": list(r.w_range), "dt": scenario.dt,
         "sigma": list(scenario.noise.sigma), "model": model.fingerprint(),
         "spec": asdict(spec), "version": VERSION}
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _axis(lo: float, hi: float, cell: float) -> np.ndarray:
    n = max(2, int(math.ceil((hi - lo) / cell - 1e-9)) + 1)
    return np.linspace(lo, hi, n)


def _prev_nodes(scenario: Scenario, model: PlantModel, spec: KernelSpec):
    lo, hi = scenario.robot.u_min, scenario.robot.u_max
    if not model.uses_previous_command:
        return np.clip(np.zeros((1, 2)), lo, hi), (1, 1)
    v = np.linspace(lo[0], hi[0], spec.prev_v)
    w = np.linspace(lo[1], hi[1], spec.prev_w)
    return np.stack(np.meshgrid(v, w, indexing="ij"), -1).reshape(-1, 2), (spec.prev_v,
                                                                           spec.prev_w)


def control_grid(scenario: Scenario, spec: KernelSpec) -> np.ndarray:
    """The construction's controls: ``n_v`` × ``n_w`` evenly over the control box."""
    lo, hi = scenario.robot.u_min, scenario.robot.u_max
    v = np.linspace(lo[0], hi[0], spec.n_v)
    w = np.linspace(lo[1], hi[1], spec.n_w)
    return np.stack(np.meshgrid(v, w, indexing="ij"), -1).reshape(-1, 2)


def _path(model: PlantModel, x0: np.ndarray, U: np.ndarray, P: np.ndarray, dt: float,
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
    ref = _path(model, x0, U[:, None, :], prev[None, :, :], dt, n)  # (nu, np, n, 3)
    var = _path(model, x0, U[:, None, None, :], moved[None], dt, n)  # (nu, np, 25, n, 3)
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
class _Setup:
    """The pieces of one construction (see :func:`compute_kernel`)."""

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
    mids: np.ndarray | None  # (nθ, np, nu, s, 2) nearest-node shifts of path samples
    next_prev: np.ndarray  # (nu,) previous-command cell after each control
    box: tuple[float, float, float]
    free: np.ndarray  # (nx, ny) nodes whose cell is clear of everything: K₀
    path_free: np.ndarray | None  # (nx, ny) nodes a path sample may be nearest to
    lag: tuple[float, float]


def _setup(scenario: Scenario, model: PlantModel, spec: KernelSpec) -> _Setup:
    xmin, xmax, ymin, ymax = scenario.arena.bounds
    x, y = _axis(xmin, xmax, spec.cell), _axis(ymin, ymax, spec.cell)
    hx, hy, ht = x[1] - x[0], y[1] - y[0], 2.0 * math.pi / spec.headings
    theta = -math.pi + ht * np.arange(spec.headings)
    prev, prev_shape = _prev_nodes(scenario, model, spec)
    # a lagged model's controls are the previous-command nodes: its transitions between
    # nodes are exact, and the lag of an off-node command is one step's extra spread
    U = prev if model.uses_previous_command else control_grid(scenario, spec)
    lo, hi = scenario.robot.u_min, scenario.robot.u_max
    n = spec.path_samples if model.swept else 1
    x0 = np.stack([np.zeros_like(theta), np.zeros_like(theta), theta], -1)
    P = _path(model, x0[:, None, None, :], U[None, None], prev[None, :, None, :],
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
    return _Setup(x, y, theta, prev, prev_shape, U, first, length, keys, lid, mids,
                  prev_cell(prev, prev_shape, U), box, free, path_free, lag)


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def _runs(A: np.ndarray, axis: int, lengths: list[int], periodic: bool = False):
    """Yield (L, R) for each L of ``lengths`` (increasing): R[..., i, ...] = all of A[...,
    i..i+L-1, ...] along ``axis`` (past the end is not in A unless ``periodic``). Each R
    extends the last by one shift."""
    R, done = A.copy(), 1
    n = A.shape[axis]
    for L in lengths:
        while done < L:
            if periodic:
                R &= np.roll(A, -done, axis=axis)
            else:
                head = [slice(None)] * A.ndim
                tail = [slice(None)] * A.ndim
                head[axis], tail[axis] = slice(0, n - done), slice(done, n)
                R[tuple(head)] &= A[tuple(tail)]
                head[axis] = slice(n - done, n)
                R[tuple(head)] = False
            done += 1
        yield L, R


def _eroded(K: np.ndarray, keys: list[tuple[int, int, int]], pad: int,
            out: np.ndarray | None = None) -> np.ndarray:
    """E[l][p, t, pad + i, pad + j] = all of K[p, t..t+Lt-1 (periodic), i..i+Lx-1,
    j..j+Ly-1] for each box length ``keys[l]`` = (Lx, Ly, Lt) (outside the grid is not in
    K); ``pad`` cells of False around x and y. The runs in x are shared by the lengths of
    one Lx, those in y by one (Lx, Ly). ``out``: an earlier result of the same shape to
    reuse (its pad is still False)."""
    npv, nt, nx, ny = K.shape
    shape = (len(keys), npv, nt, nx + 2 * pad, ny + 2 * pad)
    E = np.zeros(shape, dtype=bool) if out is None or out.shape != shape else out
    where = {L: i for i, L in enumerate(keys)}
    for lx, X in _runs(K, 2, sorted({L[0] for L in keys})):
        for ly, Y in _runs(X, 3, sorted({L[1] for L in keys if L[0] == lx})):
            lts = sorted({L[2] for L in keys if L[:2] == (lx, ly)})
            for lt, T in _runs(Y, 1, lts, periodic=True):
                E[where[(lx, ly, lt)], :, :, pad:pad + nx, pad:pad + ny] = T
    return E


WHOLE_SLICE = 16  # a slice's controls are tried on the whole slice while more than
# 1/WHOLE_SLICE of its cells is still pending, then on those cells alone, all at once


def _sweep(K: np.ndarray, s: _Setup, pad: int, lagged: int = 0,
           order: np.ndarray | None = None,
           buffer: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One backward step: the nodes of K from which some control sends the disturbance box
    into K (with the spread of an off-node previous command when ``lagged``).

    Per (previous command, heading) slice the controls are tried in ``order`` ((nθ, np, nu)
    indices; the slowest first when None): on the whole slice while many of its nodes have
    no control yet, then, for the few left, every remaining control at once on those nodes
    alone. The result is the same set as trying every control on every node. Returns it
    and, per slice, how many nodes each control settled first (the next step's order).
    ``buffer``: a list holding the eroded arrays of an earlier step, reused in place."""
    npv, nt, nx, ny = K.shape
    nu = len(s.U)
    first, lid, keys = s.first[lagged], s.lid[lagged], s.keys[lagged]
    E = _eroded(K, keys, pad, buffer[0] if buffer else None)
    if buffer is not None:
        buffer[:] = [E]
    F = None if s.path_free is None else np.pad(s.path_free, pad)
    flat, Fflat = E.reshape(-1), None if F is None else F.reshape(-1)
    NX, NY = nx + 2 * pad, ny + 2 * pad
    if order is None:
        order = np.broadcast_to(np.lexsort((np.abs(s.U[:, 1]), np.abs(s.U[:, 0]))),
                                (nt, npv, nu))
    out = np.zeros_like(K)
    settled = np.zeros((nt, npv, nu), dtype=np.int64)
    ok = np.empty((nx, ny), dtype=bool)
    few = max(1, nx * ny // WHOLE_SLICE)
    for p in range(npv):
        for t in range(nt):
            pending = K[p, t].copy()
            left = int(np.count_nonzero(pending))
            tried = 0
            while left > few and tried < nu:
                u = order[t, p, tried]
                di, dj, dk = first[t, p, u]
                np.copyto(ok, E[lid[t, p, u], s.next_prev[u], (t + dk) % nt,
                                pad + di:pad + di + nx, pad + dj:pad + dj + ny])
                if F is not None:
                    for mi, mj in s.mids[t, p, u]:  # type: ignore[index]
                        ok &= F[pad + mi:pad + mi + nx, pad + mj:pad + mj + ny]
                np.greater(pending, ok, out=pending)  # pending and not settled by u
                now = int(np.count_nonzero(pending))
                settled[t, p, u] = left - now
                left, tried = now, tried + 1
            if left and tried < nu:
                i, j = np.nonzero(pending)
                at = i * NY + j  # the nodes' offsets in a padded slice
                R = order[t, p, tried:]
                f = first[t, p, R]  # (r, 3)
                base = ((lid[t, p, R] * npv + s.next_prev[R]) * nt + (t + f[:, 2]) % nt) \
                    * (NX * NY) + (pad + f[:, 0]) * NY + pad + f[:, 1]
                good = flat.take(base[:, None] + at)  # (r, m)
                if F is not None:
                    m = s.mids[t, p, R]  # type: ignore[index]  # (r, samples, 2)
                    fb = (pad + m[..., 0]) * NY + pad + m[..., 1]
                    good &= Fflat.take(fb[..., None] + at).all(axis=1)
                some = good.any(axis=0)
                pending[i[some], j[some]] = False
                settled[t, p, R] += np.bincount(np.argmax(good[:, some], axis=0),
                                                minlength=len(R))
            out[p, t] = K[p, t] > pending
    return out, settled


def _order(settled: np.ndarray) -> np.ndarray:
    """The controls of each slice, those that settled most nodes first (stable)."""
    return np.argsort(-settled, axis=-1, kind="stable")


def compute_kernel(scenario: Scenario, model: PlantModel, spec: KernelSpec,
                   progress=None) -> Kernel:
    """The robust viability kernel of ``scenario`` on ``model`` (module docstring); for a
    lagged model also its entry set (one more backward step with the lag spread)."""
    t0 = time.perf_counter()
    s = _setup(scenario, model, spec)
    pad = int(max(np.max(np.abs(f[..., :2]) + L[..., :2])
                  for f, L in zip(s.first, s.length, strict=True))) + 1
    K = np.broadcast_to(s.free, (len(s.prev), len(s.theta)) + s.free.shape).copy()
    sizes = [int(K.sum())]
    order, buffer = None, []
    while True:
        nxt, settled = _sweep(K, s, pad, order=order, buffer=buffer)
        order = _order(settled)
        sizes.append(int(nxt.sum()))
        if progress is not None:
            progress(len(sizes) - 1, sizes[-1])
        if sizes[-1] == sizes[-2]:
            break
        K = nxt
    entry = (_sweep(K, s, pad, lagged=1, order=order, buffer=buffer)[0]
             if model.uses_previous_command else K)
    info = {"iterations": len(sizes) - 1, "cells": int(K.size), "viable_cells": sizes[-1],
            "entry_cells": int(entry.sum()), "free_cells": sizes[0],
            "time_s": round(time.perf_counter() - t0, 3),
            "lag_error": list(s.lag), "k": spec.k, "controls": len(s.U),
            "leave_probability": leave_probability(spec.k), "model": model.name,
            "spec": asdict(spec)}
    return Kernel(s.x, s.y, s.theta, s.prev, s.prev_shape, K, entry, s.box,
                  kernel_key(scenario, model, spec), info)


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/tracking/kernel``, or ``~/.cache/tracking/kernel``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "tracking" / "kernel"


def kernel_for(scenario: Scenario, model: PlantModel, spec: KernelSpec,
               cache: bool = True) -> Kernel:
    """The kernel of ``scenario`` on ``model``: from the cache, else computed and cached."""
    key = kernel_key(scenario, model, spec)
    path = cache_dir() / f"{key}.npz"
    log = logging.getLogger("tracking")
    if cache and path.is_file():
        try:
            kernel = Kernel.load(path)
            if kernel.key == key:
                return kernel
        except UserError as exc:  # a damaged cache entry is ours: say so and recompute
            log.warning(f"safety kernel: ignoring cached {path}: {exc}")
    log.info(f"safety kernel: computing it for {scenario.name} ({model.name} model; "
             f"cached in {path})")
    kernel = compute_kernel(scenario, model, spec)
    if cache:
        kernel.save(path)
    return kernel


__all__ = ["Kernel", "KernelSpec", "MODEL_ERROR", "cache_dir", "compute_kernel",
           "control_grid", "kernel_for", "kernel_key", "lag_error", "leave_probability",
           "model_error"]
