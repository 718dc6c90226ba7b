"""The search space of a study: ``--space KEY=LOW:HIGH[:log]`` or ``--space KEY=A,B,...``.

A key is any ``--set`` key (a scenario value such as ``cost.R`` or a controller or
simulator option such as ``cec.horizon``). A range over an integer option is sampled as
an integer; every other range as a float, on a log scale with ``:log``. A comma list is a
categorical choice (``cost.heading=report,wrapped``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from typing import Any

from tracking.core.errors import UserError
from tracking.experiments import registry
from tracking.experiments.arguments import parse_sets
from tracking.experiments.registry import SCENARIO_TABLES
from tracking.problem.scenario import parse_value

# What a study may search: the runs' own options (video options change no figure).
TUNABLE = ("controller", "simulator", "safety")

Value = float | int | str | bool


@dataclass(frozen=True)
class Param:
    """One searched ``--set`` key: a range (``low``, ``high``, ``log``, ``integer``) or,
    when ``choices`` is not empty, a categorical choice."""

    key: str
    low: float = 0.0
    high: float = 0.0
    log: bool = False
    integer: bool = False
    choices: tuple[Value, ...] = ()

    def suggest(self, trial) -> Value:
        """The value of this key in an Optuna trial."""
        if self.choices:
            return trial.suggest_categorical(self.key, list(self.choices))
        if self.integer:
            return trial.suggest_int(self.key, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.key, self.low, self.high, log=self.log)

    def ends(self) -> list[Value]:
        """The values that bound the space: both ends of a range, or every choice."""
        if self.choices:
            return list(self.choices)
        if self.integer:
            return [int(self.low), int(self.high)]
        return [self.low, self.high]

    def describe(self) -> str:
        if self.choices:
            return f"{self.key}={','.join(json.dumps(c) for c in self.choices)}"
        tail = ":log" if self.log else ""
        fmt = (lambda v: str(int(v))) if self.integer else (lambda v: f"{v:g}")
        return f"{self.key}={fmt(self.low)}:{fmt(self.high)}{tail}"

    def to_json(self) -> dict[str, Any]:
        return {"key": self.key, "low": self.low, "high": self.high, "log": self.log,
                "integer": self.integer, "choices": list(self.choices)}


def parse_space(items: list[str]) -> tuple[Param, ...]:
    """Parse ``--space`` items; every mistake is one :class:`UserError` naming the item.
    Key names are checked here too (their values against the problem in
    :func:`tracking.experiments.tune.study.validate`)."""
    if not items:
        raise UserError("--space: give at least one KEY=LOW:HIGH[:log] or KEY=A,B,...")
    out: list[Param] = []
    seen: set[str] = set()
    for item in items:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key or not text:
            raise UserError(f"--space {item}: expected KEY=LOW:HIGH[:log] or KEY=A,B,...")
        if key in seen:
            raise UserError(f"--space {key}: given twice")
        seen.add(key)
        integer = _check_key(item, key)
        if ":" not in text:
            choices = tuple(parse_value(c.strip()) for c in text.split(","))
            if len(choices) < 2 or any(c == "" for c in choices):
                raise UserError(f"--space {item}: a choice needs two or more comma-separated "
                                "values (or a range LOW:HIGH)")
            if len(set(map(json.dumps, choices))) < len(choices):
                raise UserError(f"--space {item}: a value is listed twice")
            out.append(Param(key, choices=choices))
            continue
        parts = [p.strip() for p in text.split(":")]
        log = len(parts) == 3 and parts[2] == "log"
        if len(parts) not in (2, 3) or (len(parts) == 3 and not log):
            raise UserError(f"--space {item}: expected LOW:HIGH or LOW:HIGH:log")
        low, high = (_number(item, p) for p in parts[:2])
        if integer and not (float(low).is_integer() and float(high).is_integer()):
            raise UserError(f"--space {item}: {key} is a whole number: give whole LOW and HIGH")
        if not low < high:
            raise UserError(f"--space {item}: need LOW < HIGH, got {low:g} >= {high:g}")
        if log and low <= 0:
            raise UserError(f"--space {item}: a log range needs LOW > 0, got {low:g}")
        out.append(Param(key, float(low), float(high), log, integer))
    return tuple(out)


def _number(item: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"--space {item}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UserError(f"--space {item}: {text!r} is not a finite number")
    return value


def _check_key(item: str, key: str) -> bool:
    """Refuse a key ``--set`` would not accept; True when it names an integer option."""
    try:
        parse_sets([f"{key}=0"])
    except UserError as exc:
        raise UserError(f"--space {item}: {str(exc).partition(': ')[2]}") from None
    top, _, rest = key.partition(".")
    if top in SCENARIO_TABLES:
        return False  # checked against the scenario's schema in validate()
    if registry.kind(top) not in TUNABLE:
        raise UserError(f"--space {item}: {top} options are not tunable")
    by_name = {f.name: f for f in fields(registry.options_class(top))}
    if rest not in by_name:
        raise UserError(f"--space {item}: unknown option {top}.{rest} "
                        f"(options: {', '.join(sorted(by_name))})")
    default = by_name[rest].default
    return isinstance(default, int) and not isinstance(default, bool)
