"""Policy files (``.npz``, no pickles) and the solve-once cache.

A file holds the grid, the value function and greedy policy, the solver options (JSON),
the scenario's fingerprint and how the solve went. Loading checks all of it: a file for
another scenario or another grid is refused, a corrupt or truncated one is a clear
:class:`UserError`, never a traceback.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
import zlib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from tracking.errors import UserError
from tracking.gpi.grid import Grid
from tracking.gpi.options import GPIOptions
from tracking.scenario import Scenario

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
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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


def load_policy(path: str | Path) -> PolicyData:
    """Read and check a policy file; any defect is a one-line :class:`UserError`."""
    path = Path(path)
    a = _read(path)
    what = f"{path}: damaged GPI policy file"
    need = ("version", "fingerprint", "solver_options", "info", "x", "y", "theta", "v", "w",
            "period", "periodic", "values", "policy", "far_value", "terminal_value")
    missing = [k for k in need if k not in a]
    if missing:
        raise UserError(f"{what} (missing {', '.join(missing)})")
    if int(a["version"]) != VERSION:
        raise UserError(f"{path}: policy file version {int(a['version'])}, this tracking "
                        f"reads version {VERSION}; re-solve it with `tracking gpi solve`")
    try:
        opts = json.loads(str(a["solver_options"]))
        info = json.loads(str(a["info"]))
        grid = Grid(x=a["x"].astype(float), y=a["y"].astype(float),
                    theta=a["theta"].astype(float), v=a["v"].astype(float),
                    w=a["w"].astype(float), period=int(a["period"]),
                    periodic=bool(a["periodic"]))
    except (ValueError, TypeError) as exc:
        raise UserError(f"{what} ({exc})") from None
    shape = grid.shape
    checks = [
        (a["values"].shape == shape, f"values shape {a['values'].shape} != grid {shape}"),
        (a["policy"].shape == shape, f"policy shape {a['policy'].shape} != grid {shape}"),
        (a["far_value"].shape == (grid.period + 1,), "far_value shape"),
        (a["terminal_value"].shape == shape[1:], "terminal_value shape"),
        (np.issubdtype(a["policy"].dtype, np.integer), "policy is not integer"),
        (bool(np.all(np.isfinite(a["values"]))), "values not finite"),
    ]
    for ok, reason in checks:
        if not ok:
            raise UserError(f"{what} ({reason})")
    pol = a["policy"]
    if pol.size and (pol.min() < 0 or pol.max() >= grid.n_controls):
        raise UserError(f"{what} (policy indices outside the {grid.n_controls} controls)")
    return PolicyData(grid=grid, values=a["values"].astype(float), policy=pol.astype(np.int16),
                      far_value=a["far_value"].astype(float),
                      terminal_value=a["terminal_value"].astype(float),
                      fingerprint=str(a["fingerprint"]), solver_options=opts, info=info)


def check_compatible(data: PolicyData, path: str | Path, scenario: Scenario,
                     options: GPIOptions) -> GPIOptions:
    """Refuse a policy solved for another scenario or grid; return the options with the
    file's solver options filled in where the run left them at their defaults."""
    fp = scenario.fingerprint()
    if data.fingerprint != fp:
        raise UserError(f"{path}: policy was solved for another scenario (fingerprint "
                        f"{data.fingerprint}, this scenario is {fp}); solve it again with "
                        "`tracking gpi solve`")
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
