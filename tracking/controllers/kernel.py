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
import os
import time
import zipfile
import zlib
from collections import OrderedDict
from dataclasses import asdict, dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from tracking.controllers.kernel_grid import (
    MODEL_ERROR,
    GridAxes,
    Setup,
    control_grid,
    lag_error,
    model_error,
    prev_cell,
    read_set_file,
    setup,
)
from tracking.core.errors import UserError
from tracking.core.files import atomic_output, exclusive
from tracking.plants.prediction import PlantModel
from tracking.problem.scenario import Scenario

FORMAT = "tracking-safety-kernel"
VERSION = 1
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


@dataclass(eq=False)
class Kernel(GridAxes):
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

    def prev_index(self, u_prev: Any) -> np.ndarray:
        """The previous-command cell of each command (..., 2): the nearest node."""
        return prev_cell(self.prev, self.prev_shape, u_prev)

    def contains(self, x: Any, u_prev: Any) -> np.ndarray:
        """True where the state (pose ``x`` (..., 3), previous command ``u_prev``) lies in a
        kernel cell."""
        return self.lookup(self.viable, x, self.prev_index(u_prev), False)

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
            a, (x, y, theta, prev), shape = read_set_file(path, FORMAT, VERSION)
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


def _settle_rest(pending: np.ndarray, R: np.ndarray, t: int, p: int, s: Setup, lagged: int,
                 E: np.ndarray, F: np.ndarray | None, pad: int, settled: np.ndarray) -> None:
    """The last few pending nodes of slice (p, t) against the remaining controls ``R`` all
    at once, by flat gathers: clears those some control settles, counts it in ``settled``."""
    _, npv, nt, NX, NY = E.shape
    i, j = np.nonzero(pending)
    at = i * NY + j  # the nodes' offsets in a padded slice
    f = s.first[lagged][t, p, R]  # (r, 3)
    base = ((s.lid[lagged][t, p, R] * npv + s.next_prev[R]) * nt + (t + f[:, 2]) % nt) \
        * (NX * NY) + (pad + f[:, 0]) * NY + pad + f[:, 1]
    good = E.reshape(-1).take(base[:, None] + at)  # (r, m)
    if F is not None:
        m = s.mids[t, p, R]  # type: ignore[index]  # (r, samples, 2)
        fb = (pad + m[..., 0]) * NY + pad + m[..., 1]
        good &= F.reshape(-1).take(fb[..., None] + at).all(axis=1)
    some = good.any(axis=0)
    pending[i[some], j[some]] = False
    settled[t, p, R] += np.bincount(np.argmax(good[:, some], axis=0), minlength=len(R))


def _sweep(K: np.ndarray, s: Setup, pad: int, lagged: int = 0,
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
                _settle_rest(pending, order[t, p, tried:], t, p, s, lagged, E, F, pad,
                             settled)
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
    s = setup(scenario, model, spec)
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


# The sets this process loaded or computed last, by cache file, read-only: a sweep's runs
# of one scenario share one (loading a set took 0.19 s a run, a quarter of a filtered
# MuJoCo bench's time, measured).
_IN_MEMORY: OrderedDict[str, Any] = OrderedDict()
IN_MEMORY_SETS = 4


def cached(what: str, path: Path, key: str, load, compute, name: str, cache: bool = True):
    """A computed set by its cache file: the one this process holds for it (one of its last
    ``IN_MEMORY_SETS``), else ``load(path)`` when it holds ``key``, else ``compute()``,
    saved there (when ``cache``). One process computes a set at a time (a lock beside the
    file): another asking meanwhile waits and loads it. A damaged file is said and
    recomputed. The set's arrays are read-only."""
    if not cache:
        return compute()
    held = _IN_MEMORY.get(str(path))
    if held is not None and held.key == key:
        _IN_MEMORY.move_to_end(str(path))
        return held
    log = logging.getLogger("tracking")
    with exclusive(path.with_suffix(".lock")):
        found = None
        if path.is_file():
            try:
                found = load(path)
            except UserError as exc:  # a damaged cache entry is ours: say so and recompute
                log.warning(f"{what}: ignoring cached {path}: {exc}")
        if found is None or found.key != key:
            log.info(f"{what}: computing it for {name} (cached in {path})")
            found = compute()
            found.save(path)
    for value in vars(found).values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    _IN_MEMORY[str(path)] = found
    while len(_IN_MEMORY) > IN_MEMORY_SETS:
        _IN_MEMORY.popitem(last=False)
    return found


def kernel_for(scenario: Scenario, model: PlantModel, spec: KernelSpec,
               cache: bool = True) -> Kernel:
    """The kernel of ``scenario`` on ``model``: from the cache, else computed and cached."""
    key = kernel_key(scenario, model, spec)
    return cached("safety kernel", cache_dir() / f"{key}.npz", key, Kernel.load,
                  lambda: compute_kernel(scenario, model, spec),
                  f"{scenario.name} ({model.name} model)", cache)


__all__ = ["IN_MEMORY_SETS", "Kernel", "KernelSpec", "MODEL_ERROR", "cache_dir", "cached",
           "compute_kernel", "control_grid", "kernel_for", "kernel_key", "lag_error",
           "leave_probability", "model_error"]
