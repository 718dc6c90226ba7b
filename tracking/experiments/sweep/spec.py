"""A sweep: a grid over ``--set`` keys × controllers × simulators × seeds, as tasks.

Every task is one run with a deterministic seed and a stable id, so results do not depend
on the order in which tasks run, and a stopped sweep can resume by id.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from dataclasses import asdict, dataclass, field
from typing import Any

from tracking.core.errors import UserError


@dataclass(frozen=True)
class Task:
    """One run of a sweep. ``settings`` are the swept ``--set`` keys with their values
    (``{"cost.R": 2}``); ``fixed`` the sweep-wide ``--set`` values."""

    scenario: str
    controller: str
    sim: str
    seed: int
    noise: bool
    settings: tuple[tuple[str, Any], ...]
    fixed: tuple[tuple[str, Any], ...] = ()

    @property
    def task_id(self) -> str:
        text = json.dumps(
            [self.scenario, self.controller, self.sim, self.seed, self.noise,
             [list(s) for s in self.settings], [list(s) for s in self.fixed]],
            sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def set_items(self) -> list[str]:
        """The ``--set`` items of this run (fixed ones first, swept ones win)."""
        return [f"{k}={json.dumps(v)}" for k, v in (*self.fixed, *self.settings)]


@dataclass(frozen=True)
class SweepSpec:
    scenario: str = "lissajous"
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    controllers: tuple[str, ...] = ("baseline",)
    sims: tuple[str, ...] = ("kinematic",)
    seeds: tuple[int, ...] = (0,)
    noise: bool = True
    fixed: tuple[tuple[str, Any], ...] = field(default=())

    @property
    def keys(self) -> list[str]:
        return [k for k, _ in self.grid]

    def tasks(self) -> list[Task]:
        """Configurations in grid order, seeds innermost."""
        values = [vals for _, vals in self.grid]
        out = []
        for combo in itertools.product(*values) if values else [()]:
            settings = tuple(zip(self.keys, combo, strict=True))
            for controller, sim, seed in itertools.product(self.controllers, self.sims,
                                                           self.seeds):
                out.append(Task(self.scenario, controller, sim, seed, self.noise, settings,
                                self.fixed))
        return out

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["grid"] = [[k, list(v)] for k, v in self.grid]
        d["fixed"] = [list(kv) for kv in self.fixed]
        return d


def _split_top_level(text: str) -> list[str]:
    """Split on commas outside brackets and quotes: ``1,[1,2],"a,b"`` -> 3 items."""
    items, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    items.append("".join(cur))
    return [i.strip() for i in items]


def parse_grid(items: list[str]) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    """``["cost.gamma=1,0.9", "cost.R=1,2"]`` -> ``(("cost.gamma", (1, 0.9)), ...)``."""
    from tracking.problem.scenario import parse_value

    out, seen = [], set()
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not text.strip():
            raise UserError(f"--grid {item}: expected KEY=V1,V2,...")
        if key in seen:
            raise UserError(f"--grid {key}: given twice")
        seen.add(key)
        values = tuple(parse_value(v) for v in _split_top_level(text))
        if any(v == "" for v in values):
            raise UserError(f"--grid {item}: empty value")
        out.append((key, values))
    return tuple(out)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0-19"``, ``"0,3,7"`` or ``"0-4,10"`` -> sorted unique seeds."""
    seeds: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise UserError(f"--seeds {text}: expected N, N-M or a comma list of them")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise UserError(f"--seeds {text}: range {part} is reversed")
        seeds.update(range(lo, hi + 1))
    return tuple(sorted(seeds))


def parse_names(text: str, allowed: dict[str, Any], flag: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    for n in names:
        if n not in allowed:
            raise UserError(f"{flag}: unknown name {n!r} (choose from {', '.join(allowed)})")
    if not names:
        raise UserError(f"{flag}: give at least one name")
    return names
