"""``tracking bench``: benchmarks that print figures (never timed tests). Each benchmark
is a module with ``register(subparsers)``, listed in ``BENCHES``."""

from __future__ import annotations

import importlib

BENCHES: list[str] = [
    "tracking.bench.cec",
    "tracking.bench.gpi",
    "tracking.bench.model",
    "tracking.bench.mujoco",
    "tracking.bench.suite",
    "tracking.bench.sweep",
    "tracking.bench.tune",
]


def register(sub) -> None:
    p = sub.add_parser("bench", help="run a benchmark and print its figures",
                       description="Benchmarks print medians and ratios measured side by "
                       "side in one run; --json writes them to a file.")
    bench_sub = p.add_subparsers(dest="bench", metavar="BENCH", parser_class=type(p))
    bench_sub.required = True
    for module in BENCHES:
        importlib.import_module(module).register(bench_sub)
