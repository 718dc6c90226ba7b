"""Policy files (``.npz``, no pickles) and the solve-once cache.

A file holds the grid, the value function and greedy policy, the solver options (JSON),
the scenario's fingerprint and how the solve went. Loading checks all of it: a file for
another scenario or another grid is refused, a corrupt or truncated one is a clear
:class:`UserError`, never a traceback.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
import zlib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from tracking.controllers.gpi.grid import Grid
from tracking.controllers.gpi.options import GPIOptions
from tracking.core.errors import UserError
from tracking.core.files import atomic_output
from tracking.problem.scenario import Scenario

FORMAT = "tracking-gpi-policy"
VERSION = 1


@dataclass(eq=False)
class PolicyData:
    """What the controller needs from a solve: grid, values and policy."""

    grid: Grid
    values: np.ndarray  # (T, nx, ny, nθ)
    policy: np.ndarray  # (T, nx, ny, nθ) int16 control index
    far_value: np.ndarray  # (T + 1,)
    terminal_value: np.ndarray  # (nx, ny, nθ), used after the last slice of a finite horizon
    fingerprint: str
    solver_options: dict[str, Any]
    info: dict[str, Any]


def save_policy(path: str | Path, data: PolicyData) -> None:
    """Write ``data`` to ``path`` atomically (a temporary file, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    g = data.grid
    arrays = dict(
        format=np.array(FORMAT), version=np.array(VERSION),
        fingerprint=np.array(data.fingerprint),
        solver_options=np.array(json.dumps(data.solver_options, sort_keys=True)),
        info=np.array(json.dumps(data.info, sort_keys=True)),
        x=g.x, y=g.y, theta=g.theta, v=g.v, w=g.w,
        period=np.array(g.period), periodic=np.array(g.periodic),
        values=data.values, policy=data.policy.astype(np.int16),
        far_value=data.far_value, terminal_value=data.terminal_value,
    )
    with atomic_output(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def _read(path: Path) -> dict[str, np.ndarray]:
    what = f"{path}: not a readable GPI policy file"
    if not path.is_file():
        raise UserError(f"{path}: no such policy file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        raise UserError(f"{what} ({type(exc).__name__}: {exc})") from None
    marker = arrays.get("format")
    if marker is None or marker.shape != () or str(marker) != FORMAT:
        raise UserError(f"{what} (no '{FORMAT}' marker)")
    return arrays


class _Defect(Exception):
    """What is wrong with a policy file (turned into a :class:`UserError` by the loader)."""


def _scalar(a: dict[str, np.ndarray], key: str, kinds: str, what: str) -> Any:
    arr = a[key]
    if arr.shape != () or arr.dtype.kind not in kinds:
        raise _Defect(f"{key} is not {what} (dtype {arr.dtype}, shape {arr.shape})")
    return arr.item()


def _array(a: dict[str, np.ndarray], key: str, shape: tuple[int, ...],
           kinds: str = "iuf") -> np.ndarray:
    """``a[key]`` checked for a numeric dtype of ``kinds`` and exactly ``shape``."""
    arr = a[key]
    if arr.dtype.kind not in kinds:
        raise _Defect(f"{key} has dtype {arr.dtype}, not a number")
    if arr.shape != shape:
        raise _Defect(f"{key} shape {arr.shape} != expected {shape}")
    return arr


def _axis(a: dict[str, np.ndarray], key: str) -> np.ndarray:
    """A 1-D, finite, strictly increasing axis of at least two nodes."""
    arr = a[key]
    if arr.dtype.kind not in "iuf" or arr.ndim != 1 or arr.size < 2:
        raise _Defect(f"{key} is not a 1-D numeric axis of >= 2 nodes "
                      f"(dtype {arr.dtype}, shape {arr.shape})")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        raise _Defect(f"{key} is not finite")
    if not np.all(np.diff(arr) > 0.0):
        raise _Defect(f"{key} nodes are not strictly increasing")
    return arr


def _finite(arr: np.ndarray, key: str) -> np.ndarray:
    out = arr.astype(float)
    if not np.all(np.isfinite(out)):
        raise _Defect(f"{key} not finite")
    return out


def _check(a: dict[str, np.ndarray]) -> PolicyData:
    """Every array of a policy file checked for dtype, shape and range."""
    fingerprint = _scalar(a, "fingerprint", "U", "a string")
    opts = json.loads(_scalar(a, "solver_options", "U", "a string"))
    info = json.loads(_scalar(a, "info", "U", "a string"))
    if not isinstance(opts, dict) or not isinstance(info, dict):
        raise _Defect("solver_options and info must be JSON objects")
    x, y, theta, v, w = (_axis(a, k) for k in ("x", "y", "theta", "v", "w"))
    if theta[0] < -math.pi or theta[-1] >= math.pi:
        raise _Defect(f"theta nodes [{theta[0]:.4g}, {theta[-1]:.4g}] not within [-π, π)")
    period = _scalar(a, "period", "iu", "an integer")
    if period < 1:
        raise _Defect(f"period {period} < 1")
    periodic = _scalar(a, "periodic", "b", "a boolean")
    grid = Grid(x=x, y=y, theta=theta, v=v, w=w, period=int(period), periodic=bool(periodic))
    shape = grid.shape
    values = _finite(_array(a, "values", shape), "values")
    far_value = _finite(_array(a, "far_value", (grid.period + 1,)), "far_value")
    terminal_value = _finite(_array(a, "terminal_value", shape[1:]), "terminal_value")
    pol = _array(a, "policy", shape, kinds="iu")
    if pol.size and (pol.min() < 0 or pol.max() >= grid.n_controls):
        raise _Defect(f"policy indices outside the {grid.n_controls} controls")
    return PolicyData(grid=grid, values=values, policy=pol.astype(np.int16), far_value=far_value,
                      terminal_value=terminal_value, fingerprint=str(fingerprint),
                      solver_options=opts, info=info)


def load_policy(path: str | Path) -> PolicyData:
    """Read and check a policy file: numeric dtypes and the grid's shapes for every array,
    ``period >= 1``, strictly increasing axes (θ within [-π, π)), finite values and
    policy indices within the control set. Any defect is a one-line :class:`UserError`."""
    path = Path(path)
    a = _read(path)
    what = f"{path}: damaged GPI policy file"
    need = ("version", "fingerprint", "solver_options", "info", "x", "y", "theta", "v", "w",
            "period", "periodic", "values", "policy", "far_value", "terminal_value")
    missing = [k for k in need if k not in a]
    if missing:
        raise UserError(f"{what} (missing {', '.join(missing)})")
    try:
        version = _scalar(a, "version", "iu", "an integer")
        if version != VERSION:
            raise UserError(f"{path}: policy file version {version}, this tracking reads "
                            f"version {VERSION}; re-solve it with `tracking gpi solve`")
        return _check(a)
    except _Defect as exc:
        raise UserError(f"{what} ({exc})") from None
    except (ValueError, TypeError, OverflowError) as exc:  # JSON, casts
        raise UserError(f"{what} ({type(exc).__name__}: {exc})") from None


class PolicyMismatch(UserError):
    """A policy file solved for another scenario (or the same one seen by another plant:
    MuJoCo's footprint radius). The command line adds the exact command to solve it."""


def check_compatible(data: PolicyData, path: str | Path, scenario: Scenario,
                     options: GPIOptions) -> GPIOptions:
    """Refuse a policy solved for another scenario or grid; return the options with the
    file's solver options filled in where the run left them at their defaults."""
    fp = scenario.fingerprint()
    if data.fingerprint != fp:
        raise PolicyMismatch(f"{path}: policy was solved for another scenario or plant "
                             f"(fingerprint {data.fingerprint}, this run's is {fp})")
    defaults = GPIOptions()
    merged: dict[str, Any] = {}
    for name in GPIOptions.solver_field_names():
        mine, default = getattr(options, name), getattr(defaults, name)
        if name not in data.solver_options:
            raise UserError(f"{path}: damaged GPI policy file (no solver option {name!r})")
        theirs = data.solver_options[name]
        if mine != default and mine != theirs:
            raise UserError(f"{path}: policy was solved with gpi.{name}={theirs!r}, this run "
                            f"asks for gpi.{name}={mine!r}")
        merged[name] = theirs
    keep = {f.name: getattr(options, f.name) for f in fields(GPIOptions)
            if f.name not in merged}
    try:
        return GPIOptions(**merged, **keep)
    except (TypeError, UserError) as exc:
        raise UserError(f"{path}: damaged GPI policy file (solver options: {exc})") from None


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/tracking/gpi``, or ``~/.cache/tracking/gpi``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "tracking" / "gpi"


def cache_path(scenario: Scenario, options: GPIOptions) -> Path:
    return cache_dir() / f"{scenario.fingerprint()}-{options.solver_hash()}.npz"
