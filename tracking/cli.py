"""The ``tracking`` command line. Sub-commands live in their own modules and register
themselves through ``COMMANDS``; user mistakes become one line on stderr and exit 2."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from pathlib import Path
from typing import Any

from tracking.errors import UserError

# Modules with a ``register(subparsers)`` function, in the order of ``tracking --help``.
COMMANDS: list[str] = [
    "tracking.cli_run",
    "tracking.cli_sweep",
    "tracking.cli_gpi",
    "tracking.bench",
]

SCENARIO_TABLES = {"name", "time", "robot", "noise", "reference", "arena", "cost"}


class ArgumentParser(argparse.ArgumentParser):
    """argparse that reports a usage mistake in one line (exit 2), not usage plus error."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def option_namespaces() -> set[str]:
    """Namespaces ``--set`` accepts besides the scenario's tables."""
    from tracking.controllers import CONTROLLERS
    from tracking.sim import SIMULATORS

    return set(CONTROLLERS) | set(SIMULATORS) | {"video", "safety"}


def parse_sets(items: list[str] | None) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Split ``--set KEY=VALUE`` items into scenario overrides (dotted keys) and options
    by namespace (``{"cec": {"horizon": 15}}``)."""
    from tracking.scenario import parse_value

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


def check_option_sets(option_sets: dict[str, dict[str, Any]]) -> None:
    """Validate the ``--set`` options of every namespace given, used by this run or not, so
    a typo in ``cec.horizn`` is an error even when the run is the baseline's."""
    from tracking.controllers import CONTROLLERS, controller_class
    from tracking.options import build_options
    from tracking.sim import SIMULATORS, simulator_class

    for ns, values in option_sets.items():
        if ns in CONTROLLERS:
            build_options(controller_class(ns).Options, ns, values)
        elif ns in SIMULATORS:
            build_options(simulator_class(ns).Options, ns, values)
        elif ns == "video":
            from tracking.render import VideoOptions

            build_options(VideoOptions, ns, values)
        elif ns == "safety":
            from tracking.safety import SafetyOptions

            build_options(SafetyOptions, ns, values)


def seed(text: str) -> int:
    """argparse type of a noise seed: a whole number >= 0 (numpy's seeds are)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def check_outputs(paths: dict[str, str | None], force: bool) -> None:
    """Before any work: refuse to overwrite a user's existing file without ``--force``, to
    write two outputs to one path, or to write where no file can be made (the folder is
    created when missing, as writing would)."""
    seen: dict[Path, str] = {}
    for flag, path in paths.items():
        if path is None:
            continue
        p = Path(path)
        key = p.resolve()
        if key in seen:
            raise UserError(f"{flag} {path}: the same file as {seen[key]}")
        seen[key] = flag
        if p.is_dir():
            raise UserError(f"{flag} {path}: is a directory")
        if p.exists() and not force:
            raise UserError(f"{flag} {path}: file exists (pass --force to overwrite)")
        parent = p.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"{flag} {path}: cannot create the folder {parent}: "
                            f"{exc.strerror or exc}") from None
        if not os.access(parent, os.W_OK | os.X_OK):
            raise UserError(f"{flag} {path}: the folder {parent} is not writable")


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON through a temporary file and a rename: never a half-written result."""
    from tracking.files import atomic_output

    with atomic_output(path) as fh:
        json.dump(data, fh, indent=2)
        fh.write("\n")


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="tracking",
        description="Safe trajectory tracking of a differential-drive robot: run a controller "
        "(baseline, CEC, GPI) on a simulator (kinematic, MuJoCo) and a scenario, and measure it.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=ArgumentParser)
    sub.required = True
    for module in COMMANDS:
        importlib.import_module(module).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"tracking {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tracking {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
