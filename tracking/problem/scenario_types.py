"""The scenario's frozen dataclasses: :class:`Scenario` and its tables (time, robot, noise,
arena, cost; the reference is a :class:`tracking.problem.reference.Reference`). They are made
by :func:`tracking.problem.scenario.load_scenario`, which checks every value
(:mod:`tracking.problem.scenario_checks`); ``tracking.problem.scenario`` re-exports them."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from tracking.problem.dynamics import DEFAULT_HEADING
from tracking.problem.reference import CsvReference, Reference


@dataclass(frozen=True)
class TimeConfig:
    dt: float = 0.5  # control period Δ [s]
    duration: float = 120.0  # simulated time [s]

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))


@dataclass(frozen=True)
class RobotConfig:
    start: tuple[float, float, float] = (1.5, 0.0, math.pi / 2.0)  # px [m], py [m], θ [rad]
    v_range: tuple[float, float] = (0.0, 1.0)  # [m/s]
    w_range: tuple[float, float] = (-1.0, 1.0)  # [rad/s]
    radius: float = 0.0  # footprint radius for clearance [m]

    @property
    def u_min(self) -> np.ndarray:
        return np.array([self.v_range[0], self.w_range[0]])

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.v_range[1], self.w_range[1]])


@dataclass(frozen=True)
class NoiseConfig:
    sigma: tuple[float, float, float] = (0.04, 0.04, 0.004)  # std of w in x [m], y [m], θ [rad]


@dataclass(frozen=True)
class ArenaConfig:
    bounds: tuple[float, float, float, float] = (-3.0, 3.0, -3.0, 3.0)  # xmin, xmax, ymin, ymax
    obstacles: tuple[tuple[float, float, float], ...] = ((-2.0, -2.0, 0.5), (1.0, 2.0, 0.5))

    def clearances(self, p: Any, radius: float = 0.0) -> np.ndarray:
        """Signed clearance [m] of positions ``p`` (..., 2) to every obstacle, then to the
        four walls (xmin, xmax, ymin, ymax): shape (..., n_obstacles + 4)."""
        p = np.asarray(p, dtype=float)
        x, y = p[..., 0, None], p[..., 1, None]
        xmin, xmax, ymin, ymax = self.bounds
        obs = np.asarray(self.obstacles, dtype=float).reshape(-1, 3)
        return np.concatenate([
            np.hypot(x - obs[:, 0], y - obs[:, 1]) - obs[:, 2] - radius,
            x - xmin - radius, xmax - x - radius, y - ymin - radius, ymax - y - radius],
            axis=-1)

    def clearance(self, p: Any, radius: float = 0.0) -> np.ndarray:
        """The smallest signed clearance of each position; negative means a collision."""
        return self.clearances(p, radius).min(axis=-1)


@dataclass(frozen=True)
class CostConfig:
    Q: tuple[tuple[float, float], tuple[float, float]] = ((10.0, 0.0), (0.0, 10.0))
    q: float = 10.0
    # R = 0.1·I and the wrapped heading term: the tuned defaults (README "Tuned defaults");
    # the report's R = I and heading "report" are the built-in `report` scenario's.
    R: tuple[tuple[float, float], tuple[float, float]] = ((0.1, 0.0), (0.0, 0.1))
    gamma: float = 0.9
    heading: str = DEFAULT_HEADING  # the heading term's form: a key of model.HEADING_FORMS

    @property
    def Q_matrix(self) -> np.ndarray:
        return np.array(self.Q, dtype=float)

    @property
    def R_matrix(self) -> np.ndarray:
        return np.array(self.R, dtype=float)


@dataclass(frozen=True)
class Scenario:
    """One tracking problem. ``reference`` is the built reference object (sample it with
    ``scenario.reference.sample(k)``); ``source`` says where the scenario came from."""

    name: str = "lissajous"
    time: TimeConfig = TimeConfig()
    robot: RobotConfig = RobotConfig()
    noise: NoiseConfig = NoiseConfig()
    reference: Reference = None  # type: ignore[assignment]  # filled by load_scenario
    arena: ArenaConfig = ArenaConfig()
    cost: CostConfig = CostConfig()
    source: str = "built-in"
    overrides: tuple[str, ...] = ()  # the ``--set`` items applied, "key=value", for display

    @property
    def dt(self) -> float:
        return self.time.dt

    @property
    def steps(self) -> int:
        return self.time.steps

    def to_dict(self) -> dict[str, Any]:
        """The scenario as TOML-shaped tables, every default filled in."""

        def plain(obj) -> dict[str, Any]:
            return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)}

        return {
            "name": self.name,
            "time": plain(self.time),
            "robot": plain(self.robot),
            "noise": plain(self.noise),
            "reference": {k: _plain(v) for k, v in self.reference.params().items()},
            "arena": plain(self.arena),
            "cost": plain(self.cost),
        }

    def fingerprint(self) -> str:
        """A hash of everything that defines the problem (the CSV data included), for
        caches and saved policies; the name and source do not count."""
        d = self.to_dict()
        del d["name"]
        if isinstance(self.reference, CsvReference):
            ref = self.reference
            blob = np.concatenate([ref.t, ref.xy.ravel(), ref.theta_unwrapped]).tobytes()
            d["reference"]["data_sha256"] = hashlib.sha256(blob).hexdigest()
            del d["reference"]["path"]
        text = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _plain(v: Any) -> Any:
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


__all__ = ["ArenaConfig", "CostConfig", "NoiseConfig", "RobotConfig", "Scenario", "TimeConfig"]
