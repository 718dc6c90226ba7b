"""Procedural scenarios: random but valid and solvable problems, written as ordinary
scenario TOML (plus a CSV for the random closed curves).

Every scenario ``generate`` returns passes :func:`solvability_problems` (the rule below,
stated for users in ``docs/scenarios-generated.md``) and loads with
:func:`tracking.problem.scenario.load_scenario`.

**The rule** (passage width W = ``PASSAGE`` m):

1. every obstacle keeps a gap of at least W to each wall;
2. every two obstacles keep a gap of at least W between their circles;
3. the start keeps a clearance of at least W/2 to every obstacle and wall;
4. the reference stays at least W/2 inside the walls;
5. at least ``MIN_FREE_SHARE`` of the reference (its samples over the run) has a clearance
   of at least W/2: obstacles may sit on the reference, never cover it.

Why it makes a problem solvable: by 1 and 2 the obstacles grown by W/2 are disjoint closed
disks strictly inside the arena shrunk by W/2, and a rectangle minus disjoint disks inside
it is connected; so a robot of radius below W/2 (the point robot, MuJoCo's 0.098 m chassis)
can move between any two points of clearance W/2, the start (3) and the free part of the
reference (4, 5) among them, and a unicycle that can turn in place follows any such path.

Each scenario ``i`` of seed ``S`` draws from its own generator (seed ``[S, i]``), so
``--count 40`` starts with the 30 scenarios of ``--count 30``.
"""

from __future__ import annotations

import math
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.core.errors import ScenarioError
from tracking.problem.scenario import Scenario, scenario_from_dict

PASSAGE = 0.5  # [m] W: the passage every obstacle leaves (5 MuJoCo chassis radii)
MIN_FREE_SHARE = 0.5  # share of the reference that must be clear by W/2
BOUNDS = (-3.0, 3.0, -3.0, 3.0)
DT = 0.5
DURATION = 60.0  # [s] 120 steps
RADII = (0.15, 0.6)  # [m] obstacle radii drawn uniformly in this range
KINDS = ("lissajous", "circle", "csv")
# speed classes [m/s] of circles and random curves: slow, medium, fast
SPEEDS = ((0.12, 0.3), (0.3, 0.6), (0.6, 1.0))
CSV_SAMPLES = 241  # rows of a random curve's CSV (the last one closes the loop)


@dataclass(frozen=True)
class Generated:
    """One generated scenario: its file names, TOML text, CSV text (or None) and the
    validated :class:`Scenario` (loaded from the texts)."""

    name: str
    toml: str
    csv: str | None
    scenario: Scenario

    @property
    def files(self) -> list[str]:
        return [f"{self.name}.toml"] + ([f"{self.name}.csv"] if self.csv else [])


# --------------------------------------------------------------------------- the rule


def solvability_problems(scenario: Scenario, passage: float = PASSAGE) -> list[str]:
    """The rule of the module docstring: one line per broken clause, empty when solvable."""
    out = []
    arena = scenario.arena
    xmin, xmax, ymin, ymax = arena.bounds
    obs = arena.obstacles
    for i, (cx, cy, r) in enumerate(obs):
        gap = min(cx - r - xmin, xmax - cx - r, cy - r - ymin, ymax - cy - r)
        if gap < passage:
            out.append(f"obstacle {i + 1} leaves {gap:.3f} m to a wall (< {passage} m)")
    for i in range(len(obs)):
        for j in range(i + 1, len(obs)):
            (xi, yi, ri), (xj, yj, rj) = obs[i], obs[j]
            gap = math.hypot(xi - xj, yi - yj) - ri - rj
            if gap < passage:
                out.append(f"obstacles {i + 1} and {j + 1} leave {gap:.3f} m (< {passage} m)")
    start = float(arena.clearance(np.array(scenario.robot.start[:2])))
    if start < passage / 2:
        out.append(f"the start has clearance {start:.3f} m (< {passage / 2} m)")
    refs = scenario.reference.sample(np.arange(scenario.steps + 1))
    walls = ArenaWalls(arena.bounds).clearance(refs[:, :2])
    if walls.min() < passage / 2:
        out.append(f"the reference comes {walls.min():.3f} m from a wall (< {passage / 2} m)")
    free = float(np.mean(arena.clearance(refs[:, :2]) >= passage / 2))
    if free < MIN_FREE_SHARE:
        out.append(f"only {100 * free:.0f} % of the reference is clear by {passage / 2} m "
                   f"(< {100 * MIN_FREE_SHARE:.0f} %)")
    return out


@dataclass(frozen=True)
class ArenaWalls:
    """The walls alone (clearance of positions to the nearest wall)."""

    bounds: tuple[float, float, float, float]

    def clearance(self, p: np.ndarray) -> np.ndarray:
        xmin, xmax, ymin, ymax = self.bounds
        x, y = p[..., 0], p[..., 1]
        return np.minimum.reduce([x - xmin, xmax - x, y - ymin, ymax - y])


# --------------------------------------------------------------------------- drawing


def _lissajous(rng: np.random.Generator) -> dict:
    steps = int(rng.choice([60, 80, 100, 120]))
    i, j = [(1, 1), (1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2)][int(rng.integers(7))]
    room = 3.0 - PASSAGE / 2 - 0.05
    A, B = rng.uniform(0.8, room - 0.3, 2)
    cx = rng.uniform(-(room - A), room - A)
    cy = rng.uniform(-(room - B), room - B)
    w = 2 * math.pi / (steps * DT)
    return {"kind": "lissajous", "A": float(A), "B": float(B), "a": i * w, "b": j * w,
            "delta": float(rng.uniform(0, 2 * math.pi)), "center": [float(cx), float(cy)]}


def _circle(rng: np.random.Generator, fast_turn: bool) -> dict:
    room = 3.0 - PASSAGE / 2 - 0.05
    if fast_turn:  # heading rate v/R above the ω limit of 1 rad/s
        R = rng.uniform(0.4, 0.8)
        speed = rng.uniform(1.1, 1.6) * R
    else:
        R = rng.uniform(0.6, 2.2)
        speed = rng.uniform(*SPEEDS[int(rng.integers(3))])
    steps = max(4, round(2 * math.pi * R / (speed * DT)))  # a whole number of steps a lap
    speed = 2 * math.pi * R / (steps * DT) * (1 if rng.random() < 0.5 else -1)
    c = rng.uniform(-(room - R), room - R, 2)
    return {"kind": "circle", "center": [float(c[0]), float(c[1])], "radius": float(R),
            "speed": float(speed), "phase": float(rng.uniform(-math.pi, math.pi))}


def _curve(rng: np.random.Generator) -> tuple[dict, np.ndarray]:
    """A smooth closed random curve: a radius r(φ) = R0·(1 + Σ_k a_k cos(kφ + φ_k)),
    k = 2..4, driven at a constant speed; rows (t, x, y)."""
    room = 3.0 - PASSAGE / 2 - 0.05
    phi = np.linspace(0.0, 2 * math.pi, 2001)
    amp = rng.uniform(0.0, 0.35) * rng.dirichlet(np.ones(3))  # Σ a_k ≤ 0.35: no loops
    r = np.ones_like(phi)
    for k, (a, ph) in enumerate(zip(amp, rng.uniform(0, 2 * math.pi, 3), strict=True),
                                start=2):
        r += a * np.cos(k * phi + ph)
    xy = np.stack([r * np.cos(phi), r * np.sin(phi) * rng.uniform(0.6, 1.0)], -1)
    rot = rng.uniform(0, 2 * math.pi)
    xy = xy @ np.array([[math.cos(rot), math.sin(rot)], [-math.sin(rot), math.cos(rot)]])
    half = np.abs(xy).max(axis=0)
    scale = rng.uniform(0.5, 1.0) * (room - 0.2) / half.max()
    xy *= scale
    span = room - np.abs(xy).max(axis=0)
    xy += rng.uniform(-span, span)
    if rng.random() < 0.5:
        xy = xy[::-1]
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    speed = rng.uniform(*SPEEDS[int(rng.integers(3))])
    steps = max(8, round(s[-1] / (speed * DT)))
    period = steps * DT
    t = np.linspace(0.0, period, CSV_SAMPLES)
    q = np.interp(t / period * s[-1], s, np.arange(len(s)))
    pts = np.stack([np.interp(q, np.arange(len(s)), xy[:, 0]),
                    np.interp(q, np.arange(len(s)), xy[:, 1])], -1)
    pts[-1] = pts[0]
    return {"kind": "csv", "periodic": True}, np.column_stack([t, pts])


def _obstacles(rng: np.random.Generator, refs: np.ndarray, n: int) -> list[list[float]]:
    """Up to ``n`` obstacles satisfying clauses 1 and 2; about half centred near the
    reference, so it passes through them."""
    xmin, xmax, ymin, ymax = BOUNDS
    out: list[list[float]] = []
    for _ in range(n):
        for _try in range(200):
            r = float(rng.uniform(*RADII))
            if rng.random() < 0.5:
                p = refs[int(rng.integers(len(refs))), :2] + rng.normal(0.0, 0.6 * r, 2)
            else:
                p = rng.uniform([xmin, ymin], [xmax, ymax])
            cx, cy = float(p[0]), float(p[1])
            if min(cx - r - xmin, xmax - cx - r, cy - r - ymin, ymax - cy - r) < PASSAGE:
                continue
            if any(math.hypot(cx - ox, cy - oy) - r - orad < PASSAGE for ox, oy, orad in out):
                continue
            out.append([round(cx, 4), round(cy, 4), round(r, 4)])
            break
    return out


def _start(rng: np.random.Generator, ref0: np.ndarray, obstacles) -> list[float]:
    """A pose off the reference's first point: 0.3 to 1 m away, heading within ±90° of the
    reference's; clause 3 checked by the caller."""
    d, ang = rng.uniform(0.3, 1.0), rng.uniform(-math.pi, math.pi)
    th = ref0[2] + rng.uniform(-math.pi / 2, math.pi / 2)
    return [round(float(ref0[0] + d * math.cos(ang)), 4),
            round(float(ref0[1] + d * math.sin(ang)), 4),
            round(float(math.atan2(math.sin(th), math.cos(th))), 4)]


def _toml(name: str, ref: dict, start: list[float], obstacles, note: str) -> str:
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    lines = [f"# {note}", f'name = "{name}"', "", "[time]", f"dt = {DT}",
             f"duration = {DURATION}", "", "[robot]", f"start = {val(start)}", "",
             "[reference]"]
    lines += [f"{k} = {val(v)}" for k, v in ref.items()]
    lines += ["", "[arena]", f"bounds = {val(list(BOUNDS))}",
              "obstacles = [" + ", ".join(val(o) for o in obstacles) + "]", ""]
    return "\n".join(lines)


def generate_one(seed: int, index: int, max_tries: int = 100) -> Generated:
    """Scenario ``index`` of seed ``seed``: drawn until it satisfies the rule."""
    rng = np.random.default_rng([seed, index])
    name = f"gen-{seed}-{index:03d}"
    for _ in range(max_tries):
        kind = KINDS[int(rng.integers(len(KINDS)))]
        csv_rows = None
        if kind == "lissajous":
            ref = _lissajous(rng)
        elif kind == "circle":
            ref = _circle(rng, fast_turn=rng.random() < 0.25)
        else:
            ref, csv_rows = _curve(rng)
            ref["path"] = f"{name}.csv"
        csv_text = None
        if csv_rows is not None:
            csv_text = "t,x,y\n" + "".join(f"{t:.4f},{x:.5f},{y:.5f}\n" for t, x, y in csv_rows)
        with tempfile.TemporaryDirectory() as tmp:
            if csv_text is not None:
                (Path(tmp) / f"{name}.csv").write_text(csv_text)
            probe = scenario_from_dict({"name": name, "time": {"dt": DT, "duration": DURATION},
                                        "reference": ref, "arena": {"obstacles": []}},
                                       base_dir=Path(tmp))
            refs = probe.reference.sample(np.arange(probe.steps + 1))
            obstacles = _obstacles(rng, refs, int(rng.integers(1, 6)))
            start = _start(rng, refs[0], obstacles)
            speed = np.hypot(*np.diff(refs[:, :2], axis=0).T).max() / DT
            turn = np.abs(np.diff(np.unwrap(refs[:, 2]))).max() / DT
            note = (f"generated by `tracking scenarios generate` (seed {seed}, #{index}): "
                    f"{kind}, {len(obstacles)} obstacle(s), peak reference speed "
                    f"{speed:.2f} m/s, peak heading rate {turn:.2f} rad/s")
            text = _toml(name, ref, start, obstacles, note)
            try:
                sc = scenario_from_dict(tomllib.loads(text), source=f"{name}.toml",
                                        base_dir=Path(tmp))
            except ScenarioError:  # a start inside an obstacle: draw again
                continue
        if not solvability_problems(sc):
            return Generated(name, text, csv_text, sc)
    raise RuntimeError(f"scenario {index} of seed {seed}: no solvable draw in {max_tries}")


def generate(count: int, seed: int) -> list[Generated]:
    return [generate_one(seed, i) for i in range(count)]


__all__ = ["Generated", "MIN_FREE_SHARE", "PASSAGE", "generate", "generate_one",
           "solvability_problems"]
