"""A reference read from a CSV file with header ``t,x,y[,theta]``."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracking.core.errors import ScenarioError
from tracking.problem.dynamics import wrap_angle
from tracking.problem.reference.base import MAX_ANGLE, Reference


@dataclass(frozen=True)
class CsvReference(Reference):
    """Linear interpolation in t of the file's samples. Without a ``theta`` column the
    heading is the path's tangent. ``periodic`` repeats the file (period = last t - first
    t); otherwise the first sample holds before it and the last one after it."""

    kind = "csv"
    path: str = "ref.csv"
    periodic: bool = False
    t: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False, compare=False)
    xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False, compare=False)
    theta_unwrapped: np.ndarray = field(
        default_factory=lambda: np.zeros(0), repr=False, compare=False
    )

    @classmethod
    def load(cls, path: str, periodic: bool, base_dir: Path, source: str, dt: float):
        """Read and check the file; every problem is a ScenarioError on ``reference.path``."""
        file = (base_dir / path) if not Path(path).is_absolute() else Path(path)
        key = "reference.path"
        try:
            with open(file, newline="") as fh:
                rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
        except FileNotFoundError:
            raise ScenarioError(source, key,
                                f"file not found: {path} (looked for {file})") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(source, key, f"cannot read {path}: {exc}") from None
        if not rows:
            raise ScenarioError(source, key, f"{path} is empty")
        header = [c.strip().lower() for c in rows[0]]
        if header not in (["t", "x", "y"], ["t", "x", "y", "theta"]):
            raise ScenarioError(
                source, key, f"{path}: header must be t,x,y or t,x,y,theta, got {','.join(header)}"
            )
        data = []
        for i, row in enumerate(rows[1:], start=2):
            if len(row) != len(header):
                raise ScenarioError(
                    source, key, f"{path} line {i}: {len(row)} columns, expected {len(header)}"
                )
            try:
                data.append([float(c) for c in row])
            except ValueError:
                raise ScenarioError(source, key, f"{path} line {i}: not a number: {row}") from None
        if len(data) < 2:
            raise ScenarioError(source, key, f"{path}: needs at least 2 rows, has {len(data)}")
        arr = np.array(data)
        if not np.all(np.isfinite(arr)):
            raise ScenarioError(source, key, f"{path}: contains a non-finite value")
        t = arr[:, 0]
        if np.any(np.diff(t) <= 0.0):
            bad = int(np.argmax(np.diff(t) <= 0.0)) + 3
            raise ScenarioError(source, key, f"{path} line {bad}: time is not increasing")
        if arr.shape[1] == 4 and np.abs(arr[:, 3]).max() > MAX_ANGLE:
            bad = int(np.argmax(np.abs(arr[:, 3]) > MAX_ANGLE)) + 2
            raise ScenarioError(source, key, f"{path} line {bad}: theta {arr[bad - 2, 3]:g} rad "
                                f"is beyond ±{MAX_ANGLE:g} rad")
        xy = arr[:, 1:3]
        if arr.shape[1] == 4:
            theta = np.unwrap(arr[:, 3])
        else:
            theta = np.unwrap(np.arctan2(np.gradient(xy[:, 1], t), np.gradient(xy[:, 0], t)))
        return cls(path=path, periodic=periodic, t=t, xy=xy, theta_unwrapped=theta, dt=dt)

    def at(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.periodic:
            t = self.t[0] + np.mod(t - self.t[0], self.t[-1] - self.t[0])
        x = np.interp(t, self.t, self.xy[:, 0])
        y = np.interp(t, self.t, self.xy[:, 1])
        heading = wrap_angle(np.interp(t, self.t, self.theta_unwrapped))
        return np.stack([x, y, heading], axis=-1)

    @property
    def period_s(self) -> float | None:
        return float(self.t[-1] - self.t[0]) if self.periodic else None

    def speed_floor(self) -> tuple[float, str]:
        """The top speed of the interpolated path: the fastest segment between two rows (a
        periodic file's jump from its last row back to its first is not counted)."""
        step = np.hypot(*np.diff(self.xy, axis=0).T) / np.diff(self.t)
        return float(step.max()), "path"
