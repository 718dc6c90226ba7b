"""The safe-probability set on the safety filter's grid: for each state, the largest
probability, over the construction's controls, that the robot stays clear for the next N
periods under the scenario's Gaussian motion noise (stochastic reachability by backward
recursion, as in Abate et al., *Automatica* 2008).

**Why beside the robust kernel.** The robust kernel (:mod:`tracking.controllers.kernel`)
lets a worst-case push of k·σ act every period, in the worst direction each time, so the
push adds up like k·σ·N over N periods. The scenario's noise is Gaussian and independent
from period to period, so it adds up like σ·√N: over the few periods the robot needs to turn
away from an obstacle the robust kernel assumes several times the push the plant can give.
This set takes the noise as it is, and the filter on it keeps the probability of a collision
within the horizon below ``safety.delta``.

**The recursion** (on the grid of :mod:`tracking.controllers.kernel_grid`)::

    V_0 = 1 on K₀ (nodes whose whole cell is clear), 0 elsewhere
    W_j = G * V_j          (V blurred by the noise's Gaussian: σ per axis, with the model's
                            one-step error bound added in quadrature)
    V_{j+1}(x) = 1_{K₀}(x) · max_u  clear(x, u) · W_j(F(x, u))

where F(x, u) is the successor's nearest node (on a lagged model, the control is a
previous-command node, so the transition is exact in that axis) and clear(x, u) is 1 when
the swept path's samples keep clear (plants that move continuously). It runs for
``horizon`` periods or until no value changes by more than ``tol``. The set keeps W, the
probability of staying clear for the rest of the horizon from a successor: the filter
reads it at the successor of each control.

**What it promises** (docs/safety.md): from a state where some control has W ≥ 1 − δ,
following the best control each period keeps the robot clear for the horizon with
probability at least 1 − δ, on the grid (successors taken at their nearest node) and for a
plant that stays within the model's error bound. It is a probability, not a bound: a
noise draw may still push the robot in, with at most that probability.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import zipfile
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter1d

from tracking.controllers.kernel import cache_dir, cached
from tracking.controllers.kernel_grid import (
    GridAxes,
    Setup,
    model_error,
    prev_cell,
    read_set_file,
    setup,
)
from tracking.controllers.probability_step import CompiledSteps, compiled_steps
from tracking.core.errors import UserError
from tracking.core.files import atomic_output
from tracking.plants.prediction import PlantModel
from tracking.problem.scenario import Scenario

FORMAT = "tracking-safe-probability"
VERSION = 1
LEVELS = 65535  # a probability on the backward step's 16-bit scale


@dataclass(frozen=True)
class ProbabilitySpec:
    """What a safe-probability set is computed with (all of it is in the cache key)."""

    horizon: int = 20  # periods the probability of staying clear is taken over, at most
    tol: float = 1e-4  # ... and the recursion stops sooner when no value moves by more
    margin: float = 0.0  # [m] clearance kept beyond the footprint
    cell: float = 0.05  # [m] cell size in x and y (at most)
    headings: int = 64  # cells in θ
    n_v: int = 6  # control grid of a memoryless model
    n_w: int = 11
    prev_v: int = 5  # previous-command nodes (and controls) of a lagged model
    prev_w: int = 5
    path_samples: int = 4  # poses inside a period checked on a swept plant
    k: float = 0.0  # the grid's box (unused here: the noise enters as a Gaussian)


@dataclass(eq=False)
class SafeProbability(GridAxes):
    """A computed set: the grid's axes and W, the probability of staying clear."""

    x: np.ndarray  # (nx,) node coordinates
    y: np.ndarray  # (ny,)
    theta: np.ndarray  # (nθ,) from -π
    prev: np.ndarray  # (np, 2) previous-command nodes (one node when memoryless)
    prev_shape: tuple[int, int]
    W: np.ndarray  # (np, nθ, nx, ny) float32: staying clear from a successor there
    key: str
    info: dict[str, Any]

    def at(self, y: Any, u: Any) -> np.ndarray:
        """W at successor poses ``y`` (..., 3) reached with commands ``u`` (..., 2): the
        value of the nearest node (0 off the grid)."""
        y = np.asarray(y, dtype=float)
        p = (prev_cell(self.prev, self.prev_shape, u) if len(self.prev) > 1
             else np.zeros(y.shape[:-1], dtype=int))
        return self.value(y, np.broadcast_to(p, y.shape[:-1]))

    def value(self, y: np.ndarray, p: np.ndarray) -> np.ndarray:
        """W at poses ``y`` (..., 3) with previous-command cells ``p`` (...): the nearest
        node's (0 off the grid)."""
        return self.lookup(self.W, y, p, 0.0)

    def value_one(self, y: Any, p: int) -> float:
        """:meth:`value` for one pose (3,), in plain arithmetic (the filter's hot path)."""
        i = round((float(y[0]) - float(self.x[0])) / self.hx)
        j = round((float(y[1]) - float(self.y[0])) / self.hy)
        t = round((float(y[2]) + math.pi) / self.htheta) % len(self.theta)
        if 0 <= i < len(self.x) and 0 <= j < len(self.y):
            return float(self.W[p, t, i, j])
        return 0.0

    def save(self, path: str | Path) -> None:
        arrays = dict(format=np.array(FORMAT), version=np.array(VERSION),
                      key=np.array(self.key), info=np.array(json.dumps(self.info)),
                      x=self.x, y=self.y, theta=self.theta, prev=self.prev,
                      prev_shape=np.array(self.prev_shape), W=self.W)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> SafeProbability:
        """A set's file, checked; any defect is a one-line :class:`UserError`."""
        what = f"{path}: not a readable safe-probability file"
        try:
            a, (x, y, theta, prev), shape = read_set_file(path, FORMAT, VERSION)
            W = a["W"].astype(np.float32)
            if W.shape != (len(prev), len(theta), len(x), len(y)) or \
                    shape[0] * shape[1] != len(prev):
                raise ValueError(f"values of shape {W.shape}")
            return cls(x, y, theta, prev, shape, W,  # type: ignore[arg-type]
                       str(a["key"]), json.loads(str(a["info"])))
        except (OSError, ValueError, EOFError, KeyError, TypeError, zipfile.BadZipFile,
                zlib.error) as exc:
            raise UserError(f"{what} ({type(exc).__name__}: {exc})") from None


def probability_key(scenario: Scenario, model: PlantModel, spec: ProbabilitySpec) -> str:
    """What the set depends on, hashed (the reference and costs are not in it)."""
    r = scenario.robot
    d = {"arena": [list(scenario.arena.bounds), [list(o) for o in scenario.arena.obstacles]],
         "radius": r.radius, "v": list(r.v_range), "w": list(r.w_range), "dt": scenario.dt,
         "sigma": list(scenario.noise.sigma), "model": model.fingerprint(),
         "spec": asdict(spec), "format": FORMAT, "version": VERSION}
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def noise_cells(scenario: Scenario, model: PlantModel, s: Setup) -> tuple[float, ...]:
    """The Gaussian's standard deviation per axis in cells (x, y, θ): the scenario's σ and
    the model's one-step error bound, added in quadrature."""
    e_pos, e_th = model_error(model)
    sx, sy, st = scenario.noise.sigma
    hx, hy, ht = s.x[1] - s.x[0], s.y[1] - s.y[0], 2.0 * math.pi / len(s.theta)
    return (math.hypot(sx, e_pos) / hx, math.hypot(sy, e_pos) / hy, math.hypot(st, e_th) / ht)


def _blur(V: np.ndarray, sig: tuple[float, ...],
          compiled: CompiledSteps | None = None) -> np.ndarray:
    """V (np, nθ, nx, ny) blurred by the Gaussian (x and y: 0 off the grid; θ periodic); in
    C where it is compiled (the same bits)."""
    if compiled is not None:
        return compiled.blur(V, sig)
    W = V
    for axis, s, mode in ((2, sig[0], "constant"), (3, sig[1], "constant"),
                          (1, sig[2], "wrap")):
        if s > 1e-3:
            W = gaussian_filter1d(W, s, axis=axis, mode=mode, cval=0.0, truncate=3.0)
    return W


def _path_masks(s: Setup, pad: int) -> np.ndarray | None:
    """Per (θ, previous command, control): the nodes whose swept path keeps clear, bit-packed
    along y ((nθ, np, nu, nx, ⌈ny/8⌉) uint8), or None on a plant that jumps from sample
    to sample. They do not change from step to step, so they are made once."""
    if s.mids is None or s.path_free is None:
        return None
    nt, npv, nu = s.shift.shape[:3]
    nx, ny = s.free.shape
    F = np.pad(s.path_free, pad)
    out = np.empty((nt, npv, nu, nx, (ny + 7) // 8), dtype=np.uint8)
    ok = np.empty((nx, ny), dtype=bool)
    for t in range(nt):
        for p in range(npv):
            for u in range(nu):
                ok.fill(True)
                for mi, mj in s.mids[t, p, u]:
                    ok &= F[pad + mi:pad + mi + nx, pad + mj:pad + mj + ny]
                out[t, p, u] = np.packbits(ok, axis=-1)
    return out


def _padded(W: np.ndarray, pad: int) -> np.ndarray:
    """W as the backward step gathers it: 16-bit integers, rounded down (half the memory
    traffic; a probability's resolution is then 1.5e-5, well below any δ asked for), padded
    with zeros in x and y."""
    Wq = np.floor(W * LEVELS).astype(np.uint16)
    return np.pad(Wq, ((0, 0), (0, 0), (pad, pad), (pad, pad)))


def _backup(W: np.ndarray, s: Setup, scaled: np.ndarray, pad: int,
            masks: np.ndarray | None, compiled: CompiledSteps | None = None) -> np.ndarray:
    """One backward step: each node's best W at its successors, 0 off K₀ (``scaled``: K₀'s
    indicator over LEVELS). In C where it is compiled; else, per (previous command,
    heading) slice, the successor slices of every control are gathered at once from a
    window view of the padded W, masked by the swept path, and maxed (the same bits)."""
    npv, nt, nx, ny = W.shape
    if compiled is not None:  # it writes every value
        return compiled.backup(compiled.padded(W, LEVELS), np.empty_like(W))
    out = np.zeros_like(W)
    Wp = _padded(W, pad)
    windows = np.lib.stride_tricks.sliding_window_view(Wp, (nx, ny), axis=(2, 3))
    for p in range(npv):
        for t in range(nt):
            sh = s.shift[t, p]  # (nu, 3)
            S = windows[s.next_prev, (t + sh[:, 2]) % nt, pad + sh[:, 0], pad + sh[:, 1]]
            if masks is None:
                best = S.max(axis=0)
            else:
                ok = np.unpackbits(masks[t, p], axis=-1, count=ny).view(bool)
                best = S.max(axis=0, where=ok, initial=0)
            np.multiply(best, scaled, out=out[p, t])
    return out


def compute_probability(scenario: Scenario, model: PlantModel, spec: ProbabilitySpec,
                        progress=None, compile: bool = True) -> SafeProbability:
    """The safe-probability set of ``scenario`` on ``model`` (module docstring); its
    backward steps in C where a compiler is found (``compile``), else in numpy."""
    t0 = time.perf_counter()
    s = setup(scenario, model, spec)
    sig = noise_cells(scenario, model, s)
    pad = int(np.max(np.abs(s.shift[..., :2]))) + 2
    if s.mids is not None:
        pad = max(pad, int(np.max(np.abs(s.mids))) + 2)
    free = s.free.astype(np.float32)
    scaled = free / LEVELS
    V = np.broadcast_to(free, (len(s.prev), len(s.theta)) + free.shape).copy()
    masks = _path_masks(s, pad)
    compiled = compiled_steps(s.shift, s.next_prev, masks, scaled, pad) if compile else None
    change, steps = 1.0, 0
    while steps < spec.horizon and change > spec.tol:
        nxt = _backup(_blur(V, sig, compiled), s, scaled, pad, masks, compiled)
        change = float(np.max(np.abs(nxt - V)))
        V, steps = nxt, steps + 1
        if progress is not None:
            progress(steps, change)
    W = _blur(V, sig, compiled).astype(np.float32)
    info = {"steps": steps, "last_change": change, "cells": int(V.size),
            "free_cells": int(s.free.sum()) * len(s.prev) * len(s.theta),
            "time_s": round(time.perf_counter() - t0, 3), "noise_cells": list(sig),
            "controls": len(s.U), "model": model.name, "spec": asdict(spec),
            "compiled": compiled is not None}
    return SafeProbability(s.x, s.y, s.theta, s.prev, s.prev_shape, W,
                           probability_key(scenario, model, spec), info)


def share_at_least(safe: SafeProbability, level: float) -> float:
    """The share of the collision-free cells from which staying clear has probability at
    least ``level`` under the best control (the set the filter keeps the robot in)."""
    return float((safe.W >= level).sum()) / max(safe.info["free_cells"], 1)


def probability_for(scenario: Scenario, model: PlantModel, spec: ProbabilitySpec,
                    cache: bool = True) -> SafeProbability:
    """The set of ``scenario`` on ``model``: from the cache, else computed and cached."""
    key = probability_key(scenario, model, spec)
    return cached("safe probability", cache_dir() / f"p-{key}.npz", key,
                  SafeProbability.load, lambda: compute_probability(scenario, model, spec),
                  f"{scenario.name} ({model.name} model)", cache)


__all__ = ["ProbabilitySpec", "SafeProbability", "compute_probability", "noise_cells",
           "probability_for", "probability_key", "share_at_least"]
