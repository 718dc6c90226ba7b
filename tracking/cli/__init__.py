"""The ``tracking`` command line. Sub-commands live in their own modules and register
themselves through ``COMMANDS``; user mistakes become one line on stderr and exit 2."""

from __future__ import annotations

import argparse
import importlib
import sys

from tracking.errors import UserError

# Modules with a ``register(subparsers)`` function, in the order of ``tracking --help``.
COMMANDS: list[str] = [
    "tracking.cli.run",
    "tracking.cli.sweep",
    "tracking.cli.gpi",
    "tracking.bench",
]


class ArgumentParser(argparse.ArgumentParser):
    """argparse that reports a usage mistake in one line (exit 2), not usage plus error."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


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
