"""Command-line inputs shared by the ``tracking`` command, its benchmarks and sweeps: the
problem's arguments, ``--set KEY=VALUE`` items split into scenario values and options, and
noise seeds."""

from __future__ import annotations

import argparse
import logging
from typing import Any

from tracking.core.errors import UserError
from tracking.experiments import registry
from tracking.experiments.registry import SCENARIO_TABLES
from tracking.problem.scenario import parse_value


def add_problem_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments every command that runs the problem shares."""
    p.add_argument("--scenario", default="lissajous", metavar="NAME|PATH",
                   help="a built-in scenario name (see `tracking scenarios`) or a TOML file "
                   "(default: lissajous, the report's problem)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value or an option by dotted key, e.g. "
                   "--set cost.Q=5 --set cec.horizon=15 (repeatable)")


def option_namespaces() -> set[str]:
    """Namespaces ``--set`` accepts besides the scenario's tables (:mod:`.registry`)."""
    return registry.namespaces()


def parse_sets(items: list[str] | None) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Split ``--set KEY=VALUE`` items into scenario overrides (dotted keys) and options
    by namespace (``{"cec": {"horizon": 15}}``)."""
    scenario: dict[str, Any] = {}
    options: dict[str, dict[str, Any]] = {}
    namespaces = option_namespaces()
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--set {item}: expected KEY=VALUE")
        value = parse_value(text.strip())
        top, dot, rest = key.partition(".")
        if top in SCENARIO_TABLES:
            scenario[key] = value
        elif top in namespaces and dot and rest:
            options.setdefault(top, {})[rest] = value
        else:
            allowed = ", ".join(sorted(SCENARIO_TABLES | namespaces))
            raise UserError(f"--set {key}: unknown key (first part must be one of: {allowed})")
    return scenario, options


def set_pairs(items: list[str] | None) -> tuple[tuple[str, Any], ...]:
    """``--set KEY=VALUE`` items as (key, value) pairs in their order, checked as
    :func:`parse_sets` checks them."""
    parse_sets(items)
    return tuple((key.strip(), parse_value(text.strip()))
                 for key, _, text in (item.partition("=") for item in items or []))


def check_option_sets(option_sets: dict[str, dict[str, Any]]) -> None:
    """Validate the ``--set`` options of every namespace given, used by this run or not, so
    a typo in ``cec.horizn`` is an error even when the run is the baseline's."""
    for ns, values in option_sets.items():
        registry.build(ns, values)


def warn_unused(command: str, option_sets: dict[str, dict[str, Any]], used: set[str],
                why: str) -> None:
    """One warning line per namespace of ``--set`` options this command does not use (a
    ``cec.*`` option on a baseline run): accepted, since they are valid, but said."""
    for ns in sorted(set(option_sets) - used):
        keys = ", ".join(f"{ns}.{k}" for k in option_sets[ns])
        logging.getLogger("tracking").warning(
            f"tracking {command}: warning: --set {keys}: not used by this run ({why})")


def seed(text: str) -> int:
    """argparse type of a noise seed: a whole number >= 0 (numpy's seeds are)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value
