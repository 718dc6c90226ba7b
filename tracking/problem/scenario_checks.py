"""Scenario validation: a TOML-shaped dict (and ``--set`` overrides) into a
:class:`~tracking.problem.scenario_types.Scenario`, every bad input a :class:`ScenarioError`
naming the file, the key and the reason; and the warnings a valid scenario may deserve.

Beyond types and ranges, the checks refuse a problem no run can mean:

* a start or reference outside the arena (the footprint included), a start in an obstacle;
* an angle (``robot.start``'s heading, ``reference.phase``, ``reference.delta``, a CSV
  ``theta``) beyond ±``MAX_ANGLE`` rad: past it a float holds the angle to worse than
  1e-10 rad, and at 1e300 not at all (give headings in [-π, π), or a few turns);
* a reference faster than ``MAX_SPEED_RATIO`` times the robot's top speed
  (the larger of |``robot.v_range``|), or whose phase turns faster than ``MAX_TURN_RATIO``
  times its top yaw rate (|``robot.w_range``|): a circle's speed / radius, a Lissajous
  curve's a and b. Sampled at the control period such a reference aliases into points
  that jump about the arena, and no robot of these ranges can follow it.
"""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from tracking.core.errors import ScenarioError
from tracking.problem.dynamics import DEFAULT_HEADING, HEADING_FORMS
from tracking.problem.reference import KINDS, MAX_ANGLE, CsvReference, Reference
from tracking.problem.scenario_types import (
    ArenaConfig,
    CostConfig,
    NoiseConfig,
    RobotConfig,
    Scenario,
    TimeConfig,
)

SET_SOURCE = "--set"
MAX_STEPS = 10_000_000  # a run's arrays stay well inside memory
MAX_WEIGHT = 1e6  # cost weights above this leave the solvers no usable scaling
MAX_SPEED_RATIO = 100.0  # a reference's speed: at most this times the robot's top speed
MAX_TURN_RATIO = 100.0  # a reference's phase rate: at most this times the top yaw rate


def scenario_from_dict(
    raw: dict[str, Any],
    source: str = "<dict>",
    base_dir: Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> Scenario:
    """Validate a TOML-shaped dict (and dotted-key overrides) into a Scenario."""
    r = _Reader(raw, source, overrides or {})
    kind = r.get("reference", "kind", "lissajous", str)
    if kind not in KINDS:
        r.fail("reference", "kind", f"must be one of {', '.join(KINDS)}, got {kind!r}")
    ref_cls = KINDS[kind]
    ref_defaults = {f.name: f.default for f in fields(ref_cls) if f.repr and f.name != "dt"}
    r.check_keys(_schema(ref_defaults), kind)

    time = _time(r)
    robot = _robot(r)
    arena, noise = _arena_and_noise(r)
    cost = _cost(r)
    reference = r.reference(ref_cls, ref_defaults, time.dt, base_dir or Path.cwd())
    _check_problem(r, time, robot, arena, reference)

    name = r.get(None, "name", "scenario", str)
    return Scenario(
        name=name, time=time, robot=robot, noise=noise, reference=reference, arena=arena,
        cost=cost, source=source,
        overrides=tuple(f"{k}={v if isinstance(v, str) else json.dumps(v)}"
                        for k, v in (overrides or {}).items()),
    )


def _time(r: _Reader) -> TimeConfig:
    dt = r.number("time", "dt", 0.5, positive=True)
    duration = r.number("time", "duration", 120.0, positive=True)
    if duration / dt > MAX_STEPS:
        r.fail("time", "duration", f"{duration} s of dt = {dt} s is {duration / dt:.3g} steps, "
               f"more than {MAX_STEPS:,}")
    if abs(duration / dt - round(duration / dt)) > 1e-9 * max(1.0, duration / dt):
        r.fail("time", "duration", f"{duration} s is not a whole number of dt = {dt} s steps")
    return TimeConfig(dt, duration)


def _robot(r: _Reader) -> RobotConfig:
    start = r.vector("robot", "start", RobotConfig.start, 3)
    if abs(start[2]) > MAX_ANGLE:
        r.fail("robot", "start", f"heading {start[2]:g} rad is beyond ±{MAX_ANGLE:g} rad "
               "(give it in [-π, π))")
    return RobotConfig(
        start=tuple(start),
        v_range=tuple(r.interval("robot", "v_range", RobotConfig.v_range)),
        w_range=tuple(r.interval("robot", "w_range", RobotConfig.w_range)),
        radius=r.number("robot", "radius", 0.0, nonnegative=True),
    )


def _arena_and_noise(r: _Reader) -> tuple[ArenaConfig, NoiseConfig]:
    bounds = r.vector("arena", "bounds", ArenaConfig.bounds, 4)
    if not (bounds[0] < bounds[1] and bounds[2] < bounds[3]):
        r.fail("arena", "bounds", f"need xmin < xmax and ymin < ymax, got {bounds}")
    sigma = r.vector("noise", "sigma", NoiseConfig.sigma, 3)
    if any(s < 0 for s in sigma):
        r.fail("noise", "sigma", f"standard deviations must be >= 0, got {sigma}")
    extent = max(bounds[1] - bounds[0], bounds[3] - bounds[2])
    if max(sigma[:2]) > extent or sigma[2] > 2.0 * math.pi:
        r.fail("noise", "sigma", f"must be at most the arena's size {extent:g} m in x and y "
               f"and 2π rad in θ (a step's noise), got {sigma}")
    return ArenaConfig(bounds=tuple(bounds), obstacles=r.obstacles()), NoiseConfig(tuple(sigma))


def _cost(r: _Reader) -> CostConfig:
    cost = CostConfig(
        Q=r.spd_matrix("cost", "Q", 10.0),
        q=r.number("cost", "q", 10.0, positive=True, at_most=MAX_WEIGHT),
        R=r.spd_matrix("cost", "R", CostConfig.R[0][0]),
        gamma=r.number("cost", "gamma", 0.9),
        heading=r.get("cost", "heading", DEFAULT_HEADING, str),
    )
    if cost.heading not in HEADING_FORMS:
        r.fail("cost", "heading", f"must be one of {', '.join(HEADING_FORMS)}, "
               f"got {cost.heading!r}")
    if not 0.0 < cost.gamma <= 1.0:
        r.fail("cost", "gamma", f"must be in (0, 1], got {cost.gamma}")
    return cost


def _check_problem(r: _Reader, time: TimeConfig, robot: RobotConfig, arena: ArenaConfig,
                   reference: Reference) -> None:
    """The checks of the whole problem: the start in free space, the reference within the
    robot's reach and inside the walls."""
    problem = start_problem(robot, arena)
    if problem:
        r.fail("robot", "start", problem)
    problem = reference_rate_problem(reference, robot)
    if problem:
        r.fail("reference", *problem)
    problem = reference_problem(reference, arena, robot.radius, time.steps)
    if problem:
        r.fail(None, "reference", problem)


def reference_rate_problem(reference: Reference, robot: RobotConfig) -> tuple[str, str] | None:
    """(the key, why) when the reference is faster than ``MAX_SPEED_RATIO`` times the
    robot's top speed or turns faster than ``MAX_TURN_RATIO`` times its top yaw rate, or
    None."""
    top_v = max(abs(v) for v in robot.v_range)
    speed, key = reference.speed_floor()
    if speed > MAX_SPEED_RATIO * top_v:
        return key, (f"the reference moves at {speed:.4g} m/s or more, over "
                     f"{MAX_SPEED_RATIO:g} × the robot's top speed {top_v:g} m/s "
                     "(robot.v_range)")
    turn = reference.turn_rate()
    top_w = max(abs(w) for w in robot.w_range)
    if turn is not None and turn[0] > MAX_TURN_RATIO * top_w:
        return turn[1], (f"the reference turns at {turn[0]:.4g} rad/s, over "
                         f"{MAX_TURN_RATIO:g} × the robot's top yaw rate {top_w:g} rad/s "
                         "(robot.w_range)")
    return None


def start_problem(robot: RobotConfig, arena: ArenaConfig) -> str | None:
    """Why the start pose is not in free space (footprint radius included), or None."""
    clear = arena.clearances(np.array(robot.start[:2]), robot.radius)
    if clear.min() >= 0.0:
        return None
    i = int(np.argmin(clear))
    what = (f"inside obstacle {i + 1} {list(arena.obstacles[i])}" if i < len(arena.obstacles)
            else f"outside the arena bounds {list(arena.bounds)}")
    extra = f" (footprint radius {robot.radius:g} m included)" if robot.radius > 0 else ""
    return f"{list(robot.start[:2])} is {what}{extra}"


WALL_MARGIN = 0.15  # [m] a start closer to a wall (beyond the footprint) gets a warning
MAX_CHECKED_SAMPLES = 200_000  # reference samples the input checks look at, at most


def _reference_samples(reference: Reference, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Steps and reference poses the input checks look at: every step of the run (one
    period of a periodic reference), evenly thinned beyond MAX_CHECKED_SAMPLES."""
    period = reference.period_steps
    n = min(steps, period) if period else steps
    k = np.unique(np.linspace(0, n, min(n + 1, MAX_CHECKED_SAMPLES)).round().astype(int))
    return k, reference.sample(k)


def reference_problem(reference: Reference, arena: ArenaConfig, radius: float,
                      steps: int) -> str | None:
    """Why the reference cannot be followed inside the walls (it leaves the arena, the
    footprint radius included), or None. A reference outside the walls makes every run
    end in the wall: an error, not a run."""
    k, refs = _reference_samples(reference, steps)
    xmin, xmax, ymin, ymax = arena.bounds
    x, y = refs[:, 0], refs[:, 1]
    out = (x < xmin + radius) | (x > xmax - radius) | (y < ymin + radius) | (y > ymax - radius)
    if not out.any():
        return None
    i = int(np.argmax(out))
    extra = f", footprint radius {radius:g} m included" if radius > 0 else ""
    return (f"the reference leaves the arena {list(arena.bounds)}{extra}: at step {k[i]} "
            f"it is at ({x[i]:.3f}, {y[i]:.3f}); {100 * out.mean():.0f} % of it is outside")


def scenario_warnings(scenario: Scenario) -> list[str]:
    """What a valid scenario may have gone wrong in: one line each (the command line prints
    them on stderr and into the result file).

    * the start is within WALL_MARGIN (plus the footprint) of a wall;
    * the obstacles cover the whole reference: it is accepted, but no controller can track
      it without a collision, so the tracking figures measure only how close it gets."""
    out = []
    arena, robot = scenario.arena, scenario.robot
    walls = arena.clearances(np.array(robot.start[:2]), robot.radius)[-4:]
    if walls.min() < WALL_MARGIN:
        out.append(f"robot.start {list(robot.start[:2])} is {walls.min():.3f} m from a wall"
                   f" (closer than {WALL_MARGIN} m beyond the footprint): controllers with "
                   "a safety margin start inside it")
    if arena.obstacles:
        _, refs = _reference_samples(scenario.reference, scenario.steps)
        inside = arena.clearances(refs[:, :2], 0.0)[:, :len(arena.obstacles)].min(-1) < 0
        if inside.all():
            out.append("the obstacles cover the whole reference: every point of it lies "
                       "inside an obstacle, so tracking it means a collision")
    return out


def _schema(ref_defaults: dict[str, Any]) -> dict[str, set[str]]:
    return {
        "time": {f.name for f in fields(TimeConfig)},
        "robot": {f.name for f in fields(RobotConfig)},
        "noise": {f.name for f in fields(NoiseConfig)},
        "reference": {"kind", *ref_defaults},
        "arena": {f.name for f in fields(ArenaConfig)},
        "cost": {f.name for f in fields(CostConfig)},
    }


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class _Reader:
    """Looks values up (override, then file, then default) and names their source in
    every error."""

    def __init__(self, raw: dict[str, Any], source: str, overrides: dict[str, Any]):
        self.raw, self.source, self.overrides = raw, source, overrides

    def fail(self, table: str | None, key: str, reason: str, *, src: str | None = None):
        dotted = f"{table}.{key}" if table else key
        if src is None:
            src = SET_SOURCE if dotted in self.overrides else self.source
        raise ScenarioError(src, dotted, reason)

    def check_keys(self, schema: dict[str, set[str]], kind: str) -> None:
        for top, val in self.raw.items():
            if top == "name":
                continue
            if top not in schema:
                self.fail(None, top, f"unknown key (tables: {', '.join(schema)})", src=self.source)
            if not isinstance(val, dict):
                self.fail(None, top, "must be a table", src=self.source)
            for key in val:
                if key not in schema[top]:
                    self.fail(top, key, _unknown(schema[top], top, kind), src=self.source)
        for dotted in self.overrides:
            top, _, key = dotted.partition(".")
            if dotted == "name":
                continue
            if top not in schema or key not in schema[top]:
                allowed = schema.get(top, set(schema))
                raise ScenarioError(SET_SOURCE, dotted, _unknown(allowed, top, kind))

    def get(self, table: str | None, key: str, default: Any, typ: type | None = None) -> Any:
        dotted = f"{table}.{key}" if table else key
        if dotted in self.overrides:
            val = self.overrides[dotted]
        elif table is None:
            val = self.raw.get(key, default)
        else:
            val = self.raw.get(table, {}).get(key, default)
        if typ is not None and not isinstance(val, typ):
            self.fail(table, key, f"must be a {typ.__name__}, got {val!r}")
        return val

    def number(self, table, key, default, *, positive=False, nonnegative=False,
               at_most: float | None = None) -> float:
        v = self.get(table, key, default)
        if not _is_number(v) or not math.isfinite(v):
            self.fail(table, key, f"must be a finite number, got {v!r}")
        if positive and v <= 0:
            self.fail(table, key, f"must be > 0, got {v}")
        if nonnegative and v < 0:
            self.fail(table, key, f"must be >= 0, got {v}")
        if at_most is not None and v > at_most:
            self.fail(table, key, f"must be <= {at_most:g}, got {v:g}")
        return float(v)

    def vector(self, table, key, default, n: int) -> list[float]:
        v = self.get(table, key, list(default))
        if (not isinstance(v, list | tuple) or len(v) != n
                or not all(_is_number(x) and math.isfinite(x) for x in v)):
            self.fail(table, key, f"must be a list of {n} finite numbers, got {v!r}")
        return [float(x) for x in v]

    def interval(self, table, key, default) -> list[float]:
        lo, hi = self.vector(table, key, default, 2)
        if not lo < hi:
            self.fail(table, key, f"must be [low, high] with low < high, got {[lo, hi]}")
        return [lo, hi]

    def spd_matrix(self, table, key, default: float):
        v = self.get(table, key, default)
        if _is_number(v):
            if not (math.isfinite(v) and v > 0):
                self.fail(table, key, f"a scalar weight must be > 0, got {v}")
            m = np.eye(2) * float(v)
        else:
            ok = (isinstance(v, list) and len(v) == 2
                  and all(isinstance(row, list) and len(row) == 2 for row in v)
                  and all(_is_number(x) and math.isfinite(x) for row in v for x in row))
            if not ok:
                self.fail(table, key, f"must be a number or a 2x2 matrix, got {v!r}")
            m = np.array(v, dtype=float)
            if not np.allclose(m, m.T, rtol=0, atol=1e-12):
                self.fail(table, key, f"must be symmetric, got {v}")
            eig = np.linalg.eigvalsh(m)
            if eig.min() <= 0:
                self.fail(table, key, f"must be positive definite (eigenvalues {eig.round(6)})")
        top = float(np.abs(m).max())
        if top > MAX_WEIGHT:
            self.fail(table, key, f"weights must be <= {MAX_WEIGHT:g}, got {top:g}")
        return tuple(tuple(float(x) for x in row) for row in m)

    def obstacles(self) -> tuple[tuple[float, float, float], ...]:
        v = self.get("arena", "obstacles", [list(o) for o in ArenaConfig.obstacles])
        if not isinstance(v, list):
            self.fail("arena", "obstacles", f"must be a list of [cx, cy, radius], got {v!r}")
        out = []
        for i, o in enumerate(v):
            if (not isinstance(o, list) or len(o) != 3
                    or not all(_is_number(x) and math.isfinite(x) for x in o)):
                self.fail("arena", "obstacles",
                          f"entry {i + 1} must be [cx, cy, radius], got {o!r}")
            if o[2] <= 0:
                self.fail("arena", "obstacles", f"entry {i + 1} radius must be > 0, got {o[2]}")
            out.append(tuple(float(x) for x in o))
        return tuple(out)

    def reference(self, cls, defaults: dict[str, Any], dt: float, base_dir: Path) -> Reference:
        vals: dict[str, Any] = {}
        for key, default in defaults.items():
            if isinstance(default, bool):
                vals[key] = self.get("reference", key, default, bool)
            elif isinstance(default, str):
                vals[key] = self.get("reference", key, default, str)
            elif isinstance(default, tuple):
                vals[key] = tuple(self.vector("reference", key, default, len(default)))
            else:
                vals[key] = self.number("reference", key, default)
        if cls is CsvReference:
            # a path given with --set is the user's, relative to where they are
            from_set = "reference.path" in self.overrides
            src = SET_SOURCE if from_set else self.source
            where = Path.cwd() if from_set else base_dir
            return CsvReference.load(vals["path"], vals["periodic"], where, src, dt)
        if cls.kind == "circle" and vals["radius"] <= 0:
            self.fail("reference", "radius", f"must be > 0, got {vals['radius']}")
        for key in cls.angle_keys:
            if abs(vals[key]) > MAX_ANGLE:
                self.fail("reference", key, f"{vals[key]:g} rad is beyond ±{MAX_ANGLE:g} rad "
                          "(give it in [-π, π))")
        return cls(**vals, dt=dt)


def _unknown(allowed: set[str], table: str, kind: str) -> str:
    extra = f" for kind {kind!r}" if table == "reference" else ""
    return f"unknown key{extra} (allowed: {', '.join(sorted(allowed))})"


__all__ = ["MAX_SPEED_RATIO", "MAX_STEPS", "MAX_TURN_RATIO", "MAX_WEIGHT", "SET_SOURCE",
           "WALL_MARGIN", "reference_problem", "reference_rate_problem", "scenario_from_dict",
           "scenario_warnings", "start_problem"]
