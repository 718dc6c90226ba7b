"""The ``tracking`` command line. Sub-commands live in their own modules and register
themselves through ``COMMANDS``; user mistakes become one line on stderr and exit 2."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from tracking.core.errors import UserError

# Modules with a ``register(subparsers)`` function, in the order of ``tracking --help``.
COMMANDS: list[str] = [
    "tracking.interfaces.cli.run",
    "tracking.interfaces.cli.compare",
    "tracking.interfaces.cli.controllers",
    "tracking.interfaces.cli.sweep",
    "tracking.interfaces.cli.gpi",
    "tracking.interfaces.cli.identify",
    "tracking.interfaces.cli.tune",
    "tracking.interfaces.cli.safety",
    "tracking.experiments.bench",
]

# Benchmarks of the interfaces, added to ``tracking bench`` (the experiments layer cannot
# import the interfaces above it).
BENCHES: list[str] = ["tracking.interfaces.cli.bench_suite"]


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


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="tracking",
        description="Safe trajectory tracking of a differential-drive robot: run a controller "
        "(baseline, CEC, GPI) on a simulator (kinematic, MuJoCo) and a scenario, and measure it.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=ArgumentParser)
    sub.required = True
    for module in COMMANDS:
        added = importlib.import_module(module).register(sub)
        if module == "tracking.experiments.bench":
            for bench in BENCHES:
                importlib.import_module(bench).register(added)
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
