"""``tracking bench``: benchmarks that print figures (never timed tests). Each benchmark
is a module with ``register(subparsers)``, listed in ``BENCHES``; ``safety`` keeps its
library in :mod:`tracking.experiments.bench.safety` and its command line here."""

from __future__ import annotations

import argparse
import importlib
import os
import tempfile
from pathlib import Path

from tqdm import tqdm

from tracking.controllers import parse_controllers
from tracking.core.errors import UserError
from tracking.core.files import check_outputs, write_json_atomic
from tracking.experiments.arguments import set_pairs
from tracking.experiments.bench.safety import (
    REGRESSION_SET,
    SETS,
    SafetyBench,
    markdown_table,
    parse_filters,
    per_scenario,
    per_scenario_table,
    result_json,
    run_tasks,
    scenario_files,
    summarize,
)
from tracking.experiments.sweep import parse_names, parse_seeds
from tracking.plants import SIMULATORS
from tracking.problem.generate import generate

BENCHES: list[str] = [
    "tracking.experiments.bench.cec",
    "tracking.experiments.bench.gpi",
    "tracking.experiments.bench.model",
    "tracking.experiments.bench.mujoco",
    "tracking.experiments.bench.sweep",
    "tracking.experiments.bench.tune",
]


def register(sub):
    """Add ``tracking bench`` and its benchmarks; return its sub-parsers (the interfaces
    add theirs)."""
    p = sub.add_parser("bench", help="run a benchmark and print its figures",
                       description="Benchmarks print medians and ratios measured side by "
                       "side in one run; --json writes them to a file.")
    bench_sub = p.add_subparsers(dest="bench", metavar="BENCH", parser_class=type(p))
    bench_sub.required = True
    for module in BENCHES:
        importlib.import_module(module).register(bench_sub)
    register_safety(bench_sub)
    return bench_sub


def register_safety(sub) -> None:
    p = sub.add_parser("safety", help="collisions, clearance and tracking over many scenarios",
                       description="Run controllers x plants x safety filter off/on over a "
                       "set of scenarios and seeds on the sweep engine and print, for each, "
                       "the runs with a collision, collision steps, worst clearance, mean "
                       "tracking_error and its ratio to the baseline's, solver failures, GPI "
                       "recoveries and filter interventions.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenarios", metavar="DIR",
                     help="a folder of scenario files (default: the regression set, "
                     "tracking/scenarios/generated)")
    src.add_argument("--set-name", choices=sorted(SETS), metavar="NAME",
                     help="a committed set: regression (tracking/scenarios/generated, the "
                     "default) or held-out (tracking/scenarios/held-out, never tuned on)")
    src.add_argument("--generate", type=int, metavar="N",
                     help="generate N scenarios (seed --generate-seed) and run those")
    p.add_argument("--generate-seed", type=int, default=0, metavar="S")
    p.add_argument("--seeds", default="0-4", help="noise seeds: N, N-M or a list (default 0-4)")
    p.add_argument("--controllers", default="baseline,cec,gpi")
    p.add_argument("--sims", default="kinematic,mujoco")
    p.add_argument("--filter", default="both", metavar="SETTINGS",
                   help="the safety filter: off, on (the filter of safety.method), both "
                   "(off and on, side by side; the default) or a list of off, sampled, "
                   "kernel and probability (e.g. off,sampled,kernel,probability: every "
                   "filter side by side)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a --set value for every run (e.g. time.duration=10, gpi.n_xy=15)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--workers", type=int, default=None, help="parallel runs (default: cores)")
    p.add_argument("--address", default=None, help="a Ray cluster's address (--backend ray)")
    p.add_argument("--max-retries", type=int, default=2, metavar="N",
                   help="runs again a run whose worker process died, up to N times; then "
                   "it is a failed run naming the cause (default: 2)")
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    p.add_argument("--force", action="store_true", help="overwrite --json")
    p.set_defaults(func=cmd_safety)


def cmd_safety(args: argparse.Namespace) -> int:
    check_outputs({"--json": args.json}, args.force)
    if args.workers is not None and args.workers < 1:
        raise UserError("--workers must be >= 1")
    if args.max_retries < 0:
        raise UserError(f"--max-retries {args.max_retries}: must be >= 0")
    controllers = parse_controllers(args.controllers)  # plugins' namespaces known from here
    fixed = set_pairs(args.set)  # the keys' namespaces are checked here, their values below
    filters = parse_filters(args.filter, fixed)
    with tempfile.TemporaryDirectory() as tmp:
        scenarios, where = _scenarios(args, Path(tmp))
        bench = SafetyBench(
            scenarios=tuple(scenarios),
            controllers=controllers,
            sims=parse_names(args.sims, SIMULATORS, "--sims"), seeds=parse_seeds(args.seeds),
            filters=filters, fixed=fixed)
        bench.validate()
        tasks = bench.tasks()
        print(f"bench safety: {where} scenarios x {len(bench.controllers)} controllers x "
              f"{len(bench.sims)} plants x filter {','.join(filters)} x {len(bench.seeds)} seeds "
              f"= {len(tasks)} runs, backend {args.backend}", flush=True)
        bar = tqdm(total=len(tasks), unit="run", desc="bench safety", leave=False,
                   disable=None)
        try:
            rows = run_tasks(tasks, backend=args.backend,
                             workers=args.workers or os.cpu_count() or 1,
                             address=args.address, on_row=lambda _: bar.update(1),
                             max_retries=args.max_retries)
        finally:
            bar.close()
    summary = summarize(rows)
    print(markdown_table(summary))
    pairs = per_scenario(rows)
    if pairs:
        print()
        print(per_scenario_table(pairs))
    failed = [r for r in rows if r.get("status") != "ok"]
    for r in failed[:5]:
        print(f"failed: {Path(r['scenario']).name} {r['controller']}/{r['sim']} seed "
              f"{r['seed']}: {r.get('error', '')}")
    if args.json:
        write_json_atomic(args.json, {**result_json(bench, summary, rows),
                                      "per_scenario": pairs})
    return 0


def _scenarios(args: argparse.Namespace, tmp: Path) -> tuple[list[str], str]:
    """The scenario files to run (generated into ``tmp`` with ``--generate``) and how to
    name them in the header line."""
    if args.set_name is not None:
        scenarios = scenario_files(SETS[args.set_name])
        return scenarios, f"{len(scenarios)} from the {args.set_name} set"
    if args.generate is None:
        scenarios = scenario_files(args.scenarios or REGRESSION_SET)
        return scenarios, f"{len(scenarios)} from {args.scenarios or 'the regression set'}"
    if not 1 <= args.generate <= 10_000:
        raise UserError("--generate must be between 1 and 10000")
    for g in generate(args.generate, args.generate_seed):
        if g.csv is not None:
            (tmp / f"{g.name}.csv").write_text(g.csv)
        (tmp / f"{g.name}.toml").write_text(g.toml)
    return scenario_files(tmp), f"{args.generate} generated (seed {args.generate_seed})"
