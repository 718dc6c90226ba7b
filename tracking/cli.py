"""The ``tracking`` command line. Sub-commands live in their own modules and register
themselves through ``COMMANDS``; user mistakes become one line on stderr and exit 2."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import sys
from pathlib import Path
from typing import Any

from tracking.errors import UserError

# Modules with a ``register(subparsers)`` function, in the order of ``tracking --help``.
COMMANDS: list[str] = [
    "tracking.cli_run",
    "tracking.cli_sweep",
    "tracking.cli_gpi",
    "tracking.cli_identify",
    "tracking.cli_tune",
    "tracking.bench",
]

SCENARIO_TABLES = {"name", "time", "robot", "noise", "reference", "arena", "cost"}


class ArgumentParser(argparse.ArgumentParser):
    """argparse that reports a usage mistake in one line (exit 2), not usage plus error,
    naming the sub-command whose arguments were wrong."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        # argparse hands arguments it does not know up to the top parser, which would
        # blame `tracking` for a mistyped option of `tracking run`: parse them here.
        ns, extra = super().parse_known_args(args, namespace)
        if extra and self._subparsers is not None:
            command = self._command_parser(ns)
            if command is not None:
                command.error(f"unrecognized arguments: {' '.join(extra)}")
        return ns, extra

    def _command_parser(self, ns) -> argparse.ArgumentParser | None:
        """The innermost sub-command parser chosen in ``ns``, or None."""
        parser: argparse.ArgumentParser = self
        found = None
        while parser._subparsers is not None:
            action = next((a for a in parser._subparsers._group_actions
                           if isinstance(a, argparse._SubParsersAction)), None)
            name = getattr(ns, action.dest, None) if action else None
            if name is None or name not in action.choices:
                break
            parser = found = action.choices[name]
        return found


class _Stderr(logging.Handler):
    """Messages of the ``tracking`` logger, one line each on the current stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        print(self.format(record), file=sys.stderr)


def configure_messages(quiet: bool) -> None:
    """Show the library's progress messages (the ``tracking`` logger at INFO: a GPI solve
    and where it is cached, a folder created for an output) unless ``quiet``."""
    log = logging.getLogger("tracking")
    log.setLevel(logging.WARNING if quiet else logging.INFO)
    log.propagate = False
    if not any(isinstance(h, _Stderr) for h in log.handlers):
        log.addHandler(_Stderr())


def show_progress(args: argparse.Namespace) -> bool:
    """A progress bar: as ``--progress/--no-progress`` say, else when stderr is a
    terminal; never with ``--quiet``."""
    if getattr(args, "quiet", False):
        return False
    if getattr(args, "progress", None) is not None:
        return bool(args.progress)
    return sys.stderr.isatty()


def option_namespaces() -> set[str]:
    """Namespaces ``--set`` accepts besides the scenario's tables."""
    from tracking.controllers import CONTROLLERS
    from tracking.sim import SIMULATORS

    return set(CONTROLLERS) | set(SIMULATORS) | {"video"}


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


def check_outputs(paths: dict[str, str | None], force: bool) -> None:
    """Before any work: refuse to overwrite a user's existing file without ``--force``, to
    write two outputs to one path, or to write where no file can be made. A missing folder
    is created, with a message saying so; ``-`` (stdout), a
    character device or a FIFO is written in place (see :mod:`tracking.files`)."""
    from tracking.files import STDOUT, in_place, output_problem

    seen: dict[str, str] = {}
    for flag, path in paths.items():
        if path is None:
            continue
        p = Path(path)
        key = "stdout" if path == STDOUT else str(p.resolve())
        if key in seen:
            raise UserError(f"{flag} {path}: the same file as {seen[key]}")
        seen[key] = flag
        if path != STDOUT and not in_place(path):
            if p.is_dir():
                raise UserError(f"{flag} {path}: is a directory")
            if p.exists() and not force:
                raise UserError(f"{flag} {path}: file exists (pass --force to overwrite)")
            folder = p.resolve().parent
            if not folder.exists():
                try:
                    folder.mkdir(parents=True)
                except OSError as exc:
                    raise UserError(f"{flag} {path}: cannot create the folder {folder}: "
                                    f"{exc.strerror or exc}") from None
                logging.getLogger("tracking").info(f"created the folder {folder} for {flag}")
        problem = output_problem(path)
        if problem:
            raise UserError(f"{flag} {path}: {problem}")


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write strict JSON (a non-finite number becomes null) through a temporary file and
    a rename: never a half-written result."""
    from tracking.files import atomic_output, nulled_non_finite

    data, _ = nulled_non_finite(data)
    with atomic_output(path) as fh:
        json.dump(data, fh, indent=2, allow_nan=False)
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
    configure_messages(getattr(args, "quiet", False))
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
