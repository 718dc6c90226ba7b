"""Procedural scenarios: random but valid and solvable problems, written as ordinary
scenario TOML (plus a CSV for the CSV references), drawn from the families of
:mod:`tracking.problem.families`.

Every scenario ``generate`` returns passes :func:`solvability_problems` with its family's
passage width W (the rule below, stated per family for users in
``docs/scenarios-generated.md``) and loads with
:func:`tracking.problem.scenario.load_scenario`.

**The rule** (passage width W: ``PASSAGE`` = 0.5 m for most families, the corridor's gap
for ``corridor``, 0.25 m for ``clutter``):

1. every obstacle keeps a gap of at least W to each wall;
2. every two obstacles keep a gap of at least W between their circles;
3. the start keeps a clearance of at least W/2 to every obstacle and wall;
4. the reference stays at least W/2 inside the walls;
5. at least ``MIN_FREE_SHARE`` of the reference (its samples over the run) has a clearance
   of at least W/2: obstacles may sit on the reference, never cover it.

Why it makes a problem solvable for a robot of radius ρ < W/2 (the point robot, MuJoCo's
0.098 m chassis and 0.1 m bumper for every family's W): by 1 and 2 the obstacles grown by ρ
are disjoint closed disks strictly inside the arena shrunk by ρ, and a rectangle minus
disjoint disks inside it is connected; so the robot can move between any two points of
clearance W/2 > ρ, the start (3) and the free part of the reference (4, 5) among them, and
a unicycle that can turn in place follows any such path.

Each scenario ``i`` of seed ``S`` draws from its own generator (seed ``[S, i]`` for the
default family, ``[S, i, family]`` for the others), so ``--count 40`` starts with the 30
scenarios of ``--count 30``.
"""

from __future__ import annotations

import math
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.core.errors import ScenarioError
from tracking.problem.families import (
    BOUNDS,
    DT,
    DURATION,
    FAMILIES,
    FAMILY_NAMES,
    PASSAGE,
    Draw,
    csv_text,
)
from tracking.problem.scenario import Scenario, scenario_from_dict

MIN_FREE_SHARE = 0.5  # share of the reference that must be clear by W/2
SCENARIOS_DIR = Path(__file__).resolve().parents[1] / "scenarios"
# The committed sets: the regression set (`--count 30 --seed 11`, the default family), run by
# `tracking bench safety` and used for tuning checks; the held-out set (`--family mixed
# --count 30 --seed 18`), never used by `tracking tune` nor to choose a default.
REGRESSION_SET = SCENARIOS_DIR / "generated"
HELD_OUT_SET = SCENARIOS_DIR / "held-out"
HELD_OUT = {"family": "mixed", "count": 30, "seed": 18}


@dataclass(frozen=True)
class Generated:
    """One generated scenario: its file names, TOML text, CSV text (or None), the
    validated :class:`Scenario` (loaded from the texts), its family and passage width."""

    name: str
    toml: str
    csv: str | None
    scenario: Scenario
    family: str = "classic"
    passage: float = PASSAGE  # the W its rule holds with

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


def _toml(name: str, draw: Draw, note: str) -> str:
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    lines = [f"# {note}", f'name = "{name}"', "", "[time]",
             f"dt = {DT if draw.dt is None else draw.dt}", f"duration = {DURATION}", "",
             "[robot]", f"start = {val(draw.start)}"]
    if draw.radius is not None:
        lines.append(f"radius = {val(float(draw.radius))}")
    if draw.sigma is not None:
        lines += ["", "[noise]", f"sigma = {val([float(x) for x in draw.sigma])}"]
    lines += ["", "[reference]"]
    ref = dict(draw.ref, path=f"{name}.csv") if draw.csv is not None else draw.ref
    lines += [f"{k} = {val(v)}" for k, v in ref.items()]
    lines += ["", "[arena]", f"bounds = {val(list(BOUNDS))}",
              "obstacles = [" + ", ".join(val(o) for o in draw.obstacles) + "]", ""]
    return "\n".join(lines)


def _note(family: str, drawn: str, seed: int, index: int, draw: Draw, sc: Scenario) -> str:
    """The TOML's first line. The default family keeps the regression set's wording."""
    refs = sc.reference.sample(np.arange(sc.steps + 1))
    speed = np.hypot(*np.diff(refs[:, :2], axis=0).T).max() / sc.dt
    turn = np.abs(np.diff(np.unwrap(refs[:, 2]))).max() / sc.dt
    peaks = f"peak reference speed {speed:.2f} m/s, peak heading rate {turn:.2f} rad/s"
    if family == "classic":
        return (f"generated by `tracking scenarios generate` (seed {seed}, #{index}): "
                f"{draw.detail}, {peaks}")
    return (f"generated by `tracking scenarios generate --family {family}` (seed {seed}, "
            f"#{index}): family {drawn}, passage W = {draw.passage:g} m; {draw.detail}, {peaks}")


def _rng(seed: int, index: int, family: str) -> np.random.Generator:
    """Scenario ``index`` of seed ``seed``: the default family's stream is [seed, index]
    (the regression set's), another family's [seed, index, its place in FAMILY_NAMES]."""
    if family == "classic":
        return np.random.default_rng([seed, index])
    return np.random.default_rng([seed, index, FAMILY_NAMES.index(family)])


def generate_one(seed: int, index: int, family: str = "classic",
                 max_tries: int = 100) -> Generated:
    """Scenario ``index`` of seed ``seed`` from ``family`` (``mixed``: a family drawn at
    random for each scenario): drawn until it satisfies the rule with the family's W."""
    if family not in FAMILY_NAMES:
        raise ValueError(f"unknown family {family!r} (known: {', '.join(FAMILY_NAMES)})")
    rng = _rng(seed, index, family)
    name = f"{'gen' if family == 'classic' else family}-{seed}-{index:03d}"
    for _ in range(max_tries):
        drawn = family
        if family == "mixed":
            drawn = list(FAMILIES)[int(rng.integers(len(FAMILIES)))]
        draw = FAMILIES[drawn](rng)
        text_csv = None if draw.csv is None else csv_text(draw.csv)
        with tempfile.TemporaryDirectory() as tmp:
            if text_csv is not None:
                (Path(tmp) / f"{name}.csv").write_text(text_csv)
            try:
                sc = scenario_from_dict(tomllib.loads(_toml(name, draw, "")),
                                        source=f"{name}.toml", base_dir=Path(tmp))
            except ScenarioError:  # a start inside an obstacle: draw again
                continue
        if not solvability_problems(sc, draw.passage):
            text = _toml(name, draw, _note(family, drawn, seed, index, draw, sc))
            return Generated(name, text, text_csv, sc, drawn, draw.passage)
    raise RuntimeError(f"scenario {index} of seed {seed}: no solvable draw in {max_tries}")


def generate(count: int, seed: int, family: str = "classic") -> list[Generated]:
    return [generate_one(seed, i, family) for i in range(count)]


__all__ = ["FAMILY_NAMES", "Generated", "HELD_OUT", "HELD_OUT_SET", "MIN_FREE_SHARE",
           "PASSAGE", "REGRESSION_SET", "generate", "generate_one", "solvability_problems"]
