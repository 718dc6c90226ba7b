"""Scenarios: the problem's numbers, from TOML files or built-ins, validated into a frozen
object. Every table and key is optional (defaults are the report's problem); every bad
input is a :class:`ScenarioError` naming the file, the key and the reason.

The dataclasses live in :mod:`tracking.problem.scenario_types`, the validation in
:mod:`tracking.problem.scenario_checks`; both are re-exported here, the one place to import
them from."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from tracking.core.errors import ScenarioError
from tracking.problem.scenario_checks import (
    MAX_SPEED_RATIO,
    MAX_STEPS,
    MAX_TURN_RATIO,
    MAX_WEIGHT,
    SET_SOURCE,
    WALL_MARGIN,
    reference_problem,
    reference_rate_problem,
    scenario_from_dict,
    scenario_warnings,
    start_problem,
)
from tracking.problem.scenario_types import (
    ArenaConfig,
    CostConfig,
    NoiseConfig,
    RobotConfig,
    Scenario,
    TimeConfig,
)

BUILTIN_DIR = Path(__file__).resolve().parents[1] / "scenarios"


def builtin_names() -> list[str]:
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path = "lissajous", overrides: dict[str, Any] | None = None):
    """Load a built-in scenario by name or a TOML file by path, then apply dotted-key
    ``overrides`` (from ``--set``). Raises :class:`ScenarioError` on any bad input."""
    text_name = str(name_or_path)
    path = Path(name_or_path)
    if text_name in builtin_names() and not path.exists():
        path, source = BUILTIN_DIR / f"{text_name}.toml", f"{text_name} (built-in)"
    elif path.is_file():
        source = str(name_or_path)
    elif path.exists():
        raise ScenarioError(text_name, None, "is not a file")
    else:
        raise ScenarioError(
            text_name, None,
            f"no such scenario file or built-in (built-ins: {', '.join(builtin_names())})",
        )
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, None, f"invalid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(source, None, f"cannot read: {exc}") from None
    raw.setdefault("name", path.stem)
    return scenario_from_dict(raw, source=source, base_dir=path.parent, overrides=overrides)


def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML value (number, bool, array, quoted string), or else the
    bare text as a string (so ``reference.kind=circle`` needs no quotes)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


__all__ = ["BUILTIN_DIR", "MAX_SPEED_RATIO", "MAX_STEPS", "MAX_TURN_RATIO", "MAX_WEIGHT",
           "SET_SOURCE", "WALL_MARGIN", "ArenaConfig", "CostConfig", "NoiseConfig",
           "RobotConfig", "Scenario", "TimeConfig", "builtin_names", "load_scenario",
           "parse_value", "reference_problem", "reference_rate_problem", "scenario_from_dict",
           "scenario_warnings", "start_problem"]
