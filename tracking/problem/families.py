"""The scenario families of ``tracking scenarios generate --family NAME``: each draws one
candidate problem (reference, obstacles, start, and for ``timing`` the control period, the
noise and the footprint) from a random generator; :mod:`tracking.problem.generate` writes
it as scenario files and keeps it only when it satisfies the solvability rule with the
family's passage width W (:data:`Draw.passage`).

* ``classic`` (the default): Lissajous, circle or random closed CSV curve, 1 to 5 obstacles
  of 0.15 to 0.6 m, W = 0.5 m. Its draw is the one the committed regression set was made
  with, kept call for call.
* ``crossing``: a figure-eight (Lissajous 1:2 or 2:1, phase 0 or π, so it crosses itself at
  its centre) with a small obstacle (0.15 to 0.3 m) on the crossing or on the curve.
* ``hairpin``: an out-and-back polyline (CSV) with 1 to 3 obstacles sitting on it.
* ``polygon``: a regular triangle to hexagon (CSV, sharp corners) with an obstacle on a
  corner.
* ``corridor``: a circle through the gap between two obstacles, the gap 0.24 to 0.29 m
  (under twice CEC's 0.15 m margin, over the MuJoCo chassis's 0.196 m diameter); W is the
  gap.
* ``facing``: the start faces an obstacle 0.5 to 1.2 m ahead, the reference behind it.
* ``timing``: a classic problem with another control period (0.25, 0.2 or 1 s), the noise
  scaled by 0.5 to 2 and a footprint radius of 0 to 0.15 m.
* ``clutter``: 10 to 100 small obstacles (0.06 to 0.1 m), W = 0.25 m.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.problem.scenario import scenario_from_dict

PASSAGE = 0.5  # [m] W: the passage every obstacle leaves (5 MuJoCo chassis radii)
BOUNDS = (-3.0, 3.0, -3.0, 3.0)
DT = 0.5
DURATION = 60.0  # [s] 120 steps at DT
RADII = (0.15, 0.6)  # [m] obstacle radii drawn uniformly in this range
KINDS = ("lissajous", "circle", "csv")
# speed classes [m/s] of circles and random curves: slow, medium, fast
SPEEDS = ((0.12, 0.3), (0.3, 0.6), (0.6, 1.0))
CSV_SAMPLES = 241  # rows of a random curve's CSV (the last one closes the loop)
ROOM = 3.0 - PASSAGE / 2 - 0.05  # half-width the references keep to
DEFAULT_SIGMA = (0.04, 0.04, 0.004)  # the scenario default noise (docs/scenarios.md)
TIMING_DTS = (0.25, 0.2, 1.0)
CORRIDOR_GAP = (0.24, 0.29)  # [m]
CLUTTER_PASSAGE = 0.25  # [m]
CLUTTER_RADII = (0.06, 0.1)  # [m]
CORNER_PAUSE = 0.02  # [s] a polyline's reference turns on the spot at a corner


@dataclass
class Draw:
    """One candidate problem of a family. ``csv``: rows (t, x, y[, θ]) of a CSV reference
    (its ``path`` is filled in by the writer); ``dt``, ``radius``, ``sigma``: written only
    when not None (the scenario defaults otherwise)."""

    ref: dict
    obstacles: list[list[float]]
    start: list[float]
    detail: str
    csv: np.ndarray | None = None
    passage: float = PASSAGE
    dt: float | None = None
    radius: float | None = None
    sigma: list[float] | None = None


def csv_text(rows: np.ndarray) -> str:
    if rows.shape[1] == 3:
        return "t,x,y\n" + "".join(f"{t:.4f},{x:.5f},{y:.5f}\n" for t, x, y in rows)
    return "t,x,y,theta\n" + "".join(f"{t:.4f},{x:.5f},{y:.5f},{th:.6f}\n"
                                     for t, x, y, th in rows)


def sample_reference(ref: dict, rows: np.ndarray | None, dt: float = DT) -> np.ndarray:
    """The reference's poses at steps 0..steps of a DURATION-long run, (steps + 1, 3)."""
    name = "probe"
    ref = dict(ref, path=f"{name}.csv") if rows is not None else ref
    with tempfile.TemporaryDirectory() as tmp:
        if rows is not None:
            (Path(tmp) / f"{name}.csv").write_text(csv_text(rows))
        probe = scenario_from_dict({"name": name, "time": {"dt": dt, "duration": DURATION},
                                    "reference": ref, "arena": {"obstacles": []}},
                                   base_dir=Path(tmp))
        return probe.reference.sample(np.arange(probe.steps + 1))


# --------------------------------------------------------------------------- classic pieces


def _lissajous(rng: np.random.Generator) -> dict:
    steps = int(rng.choice([60, 80, 100, 120]))
    i, j = [(1, 1), (1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2)][int(rng.integers(7))]
    A, B = rng.uniform(0.8, ROOM - 0.3, 2)
    cx = rng.uniform(-(ROOM - A), ROOM - A)
    cy = rng.uniform(-(ROOM - B), ROOM - B)
    w = 2 * math.pi / (steps * DT)  # a period of 30 to 60 s, whole steps for every dt used
    return {"kind": "lissajous", "A": float(A), "B": float(B), "a": i * w, "b": j * w,
            "delta": float(rng.uniform(0, 2 * math.pi)), "center": [float(cx), float(cy)]}


def _circle(rng: np.random.Generator, fast_turn: bool, dt: float = DT) -> dict:
    if fast_turn:  # heading rate v/R above the ω limit of 1 rad/s
        R = rng.uniform(0.4, 0.8)
        speed = rng.uniform(1.1, 1.6) * R
    else:
        R = rng.uniform(0.6, 2.2)
        speed = rng.uniform(*SPEEDS[int(rng.integers(3))])
    steps = max(4, round(2 * math.pi * R / (speed * dt)))  # a whole number of steps a lap
    speed = 2 * math.pi * R / (steps * dt) * (1 if rng.random() < 0.5 else -1)
    c = rng.uniform(-(ROOM - R), ROOM - R, 2)
    return {"kind": "circle", "center": [float(c[0]), float(c[1])], "radius": float(R),
            "speed": float(speed), "phase": float(rng.uniform(-math.pi, math.pi))}


def _curve(rng: np.random.Generator, dt: float = DT) -> tuple[dict, np.ndarray]:
    """A smooth closed random curve: a radius r(φ) = R0·(1 + Σ_k a_k cos(kφ + φ_k)),
    k = 2..4, driven at a constant speed; rows (t, x, y)."""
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
    scale = rng.uniform(0.5, 1.0) * (ROOM - 0.2) / half.max()
    xy *= scale
    span = ROOM - np.abs(xy).max(axis=0)
    xy += rng.uniform(-span, span)
    if rng.random() < 0.5:
        xy = xy[::-1]
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    speed = rng.uniform(*SPEEDS[int(rng.integers(3))])
    steps = max(8, round(s[-1] / (speed * dt)))
    period = steps * dt
    t = np.linspace(0.0, period, CSV_SAMPLES)
    q = np.interp(t / period * s[-1], s, np.arange(len(s)))
    pts = np.stack([np.interp(q, np.arange(len(s)), xy[:, 0]),
                    np.interp(q, np.arange(len(s)), xy[:, 1])], -1)
    pts[-1] = pts[0]
    return {"kind": "csv", "periodic": True}, np.column_stack([t, pts])


def _reference(rng: np.random.Generator, dt: float = DT) -> tuple[dict, np.ndarray | None]:
    """A classic reference: Lissajous, circle (a quarter turning too fast) or CSV curve."""
    kind = KINDS[int(rng.integers(len(KINDS)))]
    if kind == "lissajous":
        return _lissajous(rng), None
    if kind == "circle":
        return _circle(rng, fast_turn=rng.random() < 0.25, dt=dt), None
    return _curve(rng, dt)


def fits(obstacle, others, passage: float) -> bool:
    """Clauses 1 and 2 of the rule for one more obstacle (cx, cy, r)."""
    xmin, xmax, ymin, ymax = BOUNDS
    cx, cy, r = obstacle
    if min(cx - r - xmin, xmax - cx - r, cy - r - ymin, ymax - cy - r) < passage:
        return False
    return all(math.hypot(cx - ox, cy - oy) - r - orad >= passage for ox, oy, orad in others)


def add_obstacles(rng: np.random.Generator, refs: np.ndarray, n: int,
                  radii: tuple[float, float] = RADII, passage: float = PASSAGE,
                  existing: list[list[float]] | None = None) -> list[list[float]]:
    """Up to ``n`` more obstacles satisfying clauses 1 and 2 (with ``existing``); about half
    centred near the reference, so it passes through them."""
    xmin, xmax, ymin, ymax = BOUNDS
    out: list[list[float]] = list(existing or [])
    for _ in range(n):
        for _try in range(200):
            r = float(rng.uniform(*radii))
            if rng.random() < 0.5:
                p = refs[int(rng.integers(len(refs))), :2] + rng.normal(0.0, 0.6 * r, 2)
            else:
                p = rng.uniform([xmin, ymin], [xmax, ymax])
            if not fits((float(p[0]), float(p[1]), r), out, passage):
                continue
            out.append([round(float(p[0]), 4), round(float(p[1]), 4), round(r, 4)])
            break
    return out


def start_near(rng: np.random.Generator, ref0: np.ndarray) -> list[float]:
    """A pose off the reference's first point: 0.3 to 1 m away, heading within ±90° of the
    reference's; clause 3 checked by the caller."""
    d, ang = rng.uniform(0.3, 1.0), rng.uniform(-math.pi, math.pi)
    th = ref0[2] + rng.uniform(-math.pi / 2, math.pi / 2)
    return [round(float(ref0[0] + d * math.cos(ang)), 4),
            round(float(ref0[1] + d * math.sin(ang)), 4),
            round(float(math.atan2(math.sin(th), math.cos(th))), 4)]


def _extras(rng: np.random.Generator, refs: np.ndarray, obstacles, most: int = 2):
    """0 to ``most`` classic obstacles besides the family's own."""
    return add_obstacles(rng, refs, int(rng.integers(0, most + 1)), existing=obstacles)


def _polyline_rows(points: np.ndarray, rng: np.random.Generator, dt: float = DT
                   ) -> np.ndarray:
    """A closed polyline (last point = first) driven at a constant speed of a random
    class, turning on the spot for CORNER_PAUSE at every inner corner; rows (t, x, y, θ)
    over a whole number of steps."""
    seg = np.diff(points, axis=0)
    length = np.hypot(*seg.T)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    speed = rng.uniform(*SPEEDS[int(rng.integers(3))])
    pauses = (len(seg) - 1) * CORNER_PAUSE
    steps = max(8, round(length.sum() / (speed * dt)))
    speed = length.sum() / (steps * dt - pauses)
    rows, t = [[0.0, *points[0], heading[0]]], 0.0
    for j in range(len(seg)):
        t += length[j] / speed
        rows.append([t, *points[j + 1], heading[j]])
        if j + 1 < len(seg):
            t += CORNER_PAUSE
            rows.append([t, *points[j + 1], heading[j + 1]])
    rows[-1][0] = steps * dt
    return np.array(rows)


# --------------------------------------------------------------------------- the families


def classic(rng: np.random.Generator) -> Draw:
    ref, rows = _reference(rng)
    kind = ref["kind"]
    refs = sample_reference(ref, rows)
    obstacles = add_obstacles(rng, refs, int(rng.integers(1, 6)))
    start = start_near(rng, refs[0])
    return Draw(ref, obstacles, start, f"{kind}, {len(obstacles)} obstacle(s)", csv=rows)


def crossing(rng: np.random.Generator) -> Draw:
    steps = int(rng.choice([60, 80, 100, 120]))
    i, j = [(1, 2), (2, 1)][int(rng.integers(2))]
    A, B = rng.uniform(0.9, ROOM - 0.3, 2)
    c = rng.uniform([-(ROOM - A), -(ROOM - B)], [ROOM - A, ROOM - B])
    w = 2 * math.pi / (steps * DT)
    ref = {"kind": "lissajous", "A": float(A), "B": float(B), "a": i * w, "b": j * w,
           "delta": float(rng.choice([0.0, math.pi])), "center": [float(c[0]), float(c[1])]}
    refs = sample_reference(ref, None)
    on_crossing = rng.random() < 0.5
    p = c if on_crossing else refs[int(rng.integers(len(refs))), :2]
    p = p + rng.normal(0.0, 0.03, 2)
    obstacles = [[round(float(p[0]), 4), round(float(p[1]), 4),
                  round(float(rng.uniform(0.15, 0.3)), 4)]]
    obstacles = _extras(rng, refs, obstacles)
    where = "on the crossing" if on_crossing else "on the curve"
    return Draw(ref, obstacles, start_near(rng, refs[0]),
                f"figure-eight {i}:{j}, a small obstacle {where}, "
                f"{len(obstacles)} obstacle(s)")


def _inside(points: np.ndarray, room: float = ROOM) -> bool:
    return bool(np.abs(points).max() <= room)


def hairpin(rng: np.random.Generator) -> Draw:
    for _ in range(100):
        n = int(rng.integers(1, 4))
        pts = [rng.uniform(-ROOM + 0.3, ROOM - 0.3, 2)]
        phi = rng.uniform(-math.pi, math.pi)
        for k in range(n):
            if k:
                phi += rng.choice([-1, 1]) * rng.uniform(math.radians(30), math.radians(120))
            pts.append(pts[-1] + rng.uniform(0.8, 2.2) * np.array([math.cos(phi), math.sin(phi)]))
        out = np.array(pts)
        if _inside(out):
            break
    points = np.concatenate([out, out[-2::-1]])  # out, then back along the same line
    rows = _polyline_rows(points, rng)
    ref = {"kind": "csv", "periodic": True}
    refs = sample_reference(ref, rows)
    seg = np.diff(out, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*seg.T))])
    obstacles: list[list[float]] = []
    for _ in range(int(rng.integers(1, 4))):
        for _try in range(50):
            q = rng.uniform(0.15, 0.95) * s[-1]
            p = np.array([np.interp(q, s, out[:, 0]), np.interp(q, s, out[:, 1])])
            p = p + rng.normal(0.0, 0.02, 2)
            ob = [round(float(p[0]), 4), round(float(p[1]), 4),
                  round(float(rng.uniform(0.15, 0.35)), 4)]
            if fits(ob, obstacles, PASSAGE):
                obstacles.append(ob)
                break
    return Draw(ref, obstacles, start_near(rng, refs[0]),
                f"hairpin of {n} segment(s), {len(obstacles)} obstacle(s) on it", csv=rows)


POLYGONS = {3: "triangle", 4: "square", 5: "pentagon", 6: "hexagon"}


def polygon(rng: np.random.Generator) -> Draw:
    n = int(rng.integers(3, 7))
    R = rng.uniform(0.9, ROOM - 0.4)
    c = rng.uniform(-(ROOM - R), ROOM - R, 2)
    ang = rng.uniform(0, 2 * math.pi) + (1 if rng.random() < 0.5 else -1) * np.arange(n + 1) * (
        2 * math.pi / n)
    points = c + R * np.stack([np.cos(ang), np.sin(ang)], -1)
    points[-1] = points[0]
    rows = _polyline_rows(points, rng)
    ref = {"kind": "csv", "periodic": True}
    refs = sample_reference(ref, rows)
    corner = points[int(rng.integers(n))] + rng.normal(0.0, 0.03, 2)
    obstacles = [[round(float(corner[0]), 4), round(float(corner[1]), 4),
                  round(float(rng.uniform(0.15, 0.4)), 4)]]
    obstacles = _extras(rng, refs, obstacles)
    return Draw(ref, obstacles, start_near(rng, refs[0]),
                f"{POLYGONS[n]}, an obstacle on a corner, {len(obstacles)} obstacle(s)",
                csv=rows)


def corridor(rng: np.random.Generator) -> Draw:
    R = rng.uniform(0.8, 2.0)
    speed = rng.uniform(*SPEEDS[int(rng.integers(2))])  # slow or medium
    steps = max(4, round(2 * math.pi * R / (speed * DT)))
    speed = 2 * math.pi * R / (steps * DT) * (1 if rng.random() < 0.5 else -1)
    c = rng.uniform(-(ROOM - R), ROOM - R, 2)
    ref = {"kind": "circle", "center": [float(c[0]), float(c[1])], "radius": float(R),
           "speed": float(speed), "phase": float(rng.uniform(-math.pi, math.pi))}
    refs = sample_reference(ref, None)
    # the corridor where the reference is at a step of the run's first two thirds
    p = refs[int(rng.integers(6, min(steps, len(refs)) * 2 // 3 + 7)), :2]
    normal = (p - c) / R
    gap = rng.uniform(*CORRIDOR_GAP)
    r_out = rng.uniform(0.25, 0.5)
    r_in = rng.uniform(0.25, min(0.5, 0.6 * (R - gap / 2)))
    a = p + normal * (gap / 2 + r_out)
    b = p - normal * (gap / 2 + r_in)
    obstacles = [[round(float(a[0]), 4), round(float(a[1]), 4), round(float(r_out), 4)],
                 [round(float(b[0]), 4), round(float(b[1]), 4), round(float(r_in), 4)]]
    (ax, ay, ar), (bx, by, br) = obstacles
    passage = math.floor((math.hypot(ax - bx, ay - by) - ar - br) * 1e4) / 1e4
    obstacles = _extras(rng, refs, obstacles)
    return Draw(ref, obstacles, start_near(rng, refs[0]),
                f"circle through a {passage:.3f} m corridor, {len(obstacles)} obstacle(s)",
                passage=passage)


def facing(rng: np.random.Generator) -> Draw:
    ref, rows = _reference(rng)
    refs = sample_reference(ref, rows)
    phi = rng.uniform(-math.pi, math.pi)
    u = np.array([math.cos(phi), math.sin(phi)])
    r = rng.uniform(0.2, 0.5)
    ahead = rng.uniform(0.5, 1.2)  # from the start to the obstacle's edge
    centre = refs[0, :2] - u * (r + rng.uniform(0.3, 0.6))  # the reference starts behind it
    start = centre - u * (ahead + r)
    th = phi + rng.uniform(-0.08, 0.08)
    obstacles = _extras(rng, refs, [[round(float(centre[0]), 4), round(float(centre[1]), 4),
                                     round(float(r), 4)]])
    start_pose = [round(float(start[0]), 4), round(float(start[1]), 4),
                  round(float(math.atan2(math.sin(th), math.cos(th))), 4)]
    return Draw(ref, obstacles, start_pose,
                f"{ref['kind']}, the start faces an obstacle {ahead:.2f} m ahead, "
                f"{len(obstacles)} obstacle(s)", csv=rows)


def timing(rng: np.random.Generator) -> Draw:
    dt = float(TIMING_DTS[int(rng.integers(len(TIMING_DTS)))])
    ref, rows = _reference(rng, dt)
    refs = sample_reference(ref, rows, dt)
    obstacles = add_obstacles(rng, refs, int(rng.integers(1, 6)))
    scale = float(rng.uniform(0.5, 2.0))
    radius = round(float(rng.uniform(0.0, 0.15)), 3)
    sigma = [round(s * scale, 5) for s in DEFAULT_SIGMA]
    return Draw(ref, obstacles, start_near(rng, refs[0]),
                f"{ref['kind']}, dt = {dt} s, noise x {scale:.2f}, footprint {radius} m, "
                f"{len(obstacles)} obstacle(s)", csv=rows, dt=dt, radius=radius, sigma=sigma)


def scatter(rng: np.random.Generator, n: int, start, radii=CLUTTER_RADII,
            passage: float = CLUTTER_PASSAGE) -> list[list[float]]:
    """Up to ``n`` obstacles spread uniformly over the arena, radii in ``radii``, each
    leaving ``passage`` to the others, the walls and the ``start`` position (clutter)."""
    xmin, xmax, ymin, ymax = BOUNDS
    obstacles: list[list[float]] = []
    candidates = rng.uniform([xmin, ymin], [xmax, ymax], (40 * n, 2))
    sizes = rng.uniform(*radii, 40 * n)
    for (x, y), r in zip(candidates, sizes, strict=True):
        if len(obstacles) == n:
            break
        ob = [round(float(x), 4), round(float(y), 4), round(float(r), 4)]
        if (math.hypot(ob[0] - start[0], ob[1] - start[1]) - ob[2] >= passage / 2
                and fits(ob, obstacles, passage)):
            obstacles.append(ob)
    return obstacles


def clutter(rng: np.random.Generator) -> Draw:
    ref, rows = _reference(rng)
    refs = sample_reference(ref, rows)
    start = start_near(rng, refs[0])
    obstacles = scatter(rng, int(rng.integers(10, 101)), start)
    return Draw(ref, obstacles, start, f"{ref['kind']}, {len(obstacles)} small obstacles",
                csv=rows, passage=CLUTTER_PASSAGE)


FAMILIES: dict[str, Callable[[np.random.Generator], Draw]] = {
    "classic": classic, "crossing": crossing, "hairpin": hairpin, "polygon": polygon,
    "corridor": corridor, "facing": facing, "timing": timing, "clutter": clutter,
}
FAMILY_NAMES = (*FAMILIES, "mixed")  # mixed: each scenario from a family drawn at random

__all__ = ["BOUNDS", "DT", "DURATION", "Draw", "FAMILIES", "FAMILY_NAMES", "PASSAGE",
           "add_obstacles", "csv_text", "sample_reference", "scatter", "start_near"]
