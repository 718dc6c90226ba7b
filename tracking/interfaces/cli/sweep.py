"""``tracking sweep`` and ``tracking report``."""

from __future__ import annotations

import argparse

from tracking.experiments.arguments import add_problem_arguments


def register(sub) -> None:
    from tracking.controllers import CONTROLLERS
    from tracking.plants import SIMULATORS

    p = sub.add_parser(
        "sweep", help="run a grid of settings x controllers x simulators x seeds",
        description="Run every combination of --grid values, controllers, simulators and "
        "seeds; rows stream into OUT/runs.csv and OUT/runs.jsonl as runs finish, with "
        "per-configuration mean, std and 95% CI in OUT/aggregate.csv. A stopped sweep "
        "resumes with --resume.")
    add_problem_arguments(p)
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a swept --set key and its values, e.g. --grid cost.gamma=1,0.9,0.8 "
                   "(repeatable: the grid is their product)")
    p.add_argument("--controllers", default="baseline",
                   help=f"comma list from {', '.join(sorted(CONTROLLERS))} or module:Class "
                   "plugins (default: baseline)")
    p.add_argument("--sims", default="kinematic",
                   help=f"comma list from {', '.join(sorted(SIMULATORS))} (default: kinematic)")
    p.add_argument("--seeds", default="0", help="seeds: N, N-M or a comma list (default: 0)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=True,
                   help="motion noise on or off (default: on)")
    p.add_argument("--out", required=True, metavar="DIR", help="the sweep's directory")
    p.add_argument("--resume", action="store_true",
                   help="finish the sweep in DIR, skipping runs already recorded")
    p.add_argument("--retry-failed", action="store_true",
                   help="with --resume: run the failed rows again")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local process pool (default) or a Ray cluster")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel runs (default: the machine's cores)")
    p.add_argument("--address", default=None,
                   help="with --backend ray: the cluster's address (default: start a local "
                   "one on 127.0.0.1). Ray has no authentication by default: anyone who "
                   "reaches a cluster's ports can run code on it")
    p.add_argument("--max-retries", type=int, default=2, metavar="N",
                   help="run again a run whose worker process died (killed, out of memory), "
                   "up to N times; then it is a failed row naming the cause (default: 2)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="a progress bar on stderr (default: when stderr is a terminal)")
    p.add_argument("--quiet", action="store_true",
                   help="print nothing on success: no summary, progress bar or message")
    p.set_defaults(func=cmd_sweep)

    r = sub.add_parser("report", help="write a Markdown report and figures of a sweep",
                       description="Read SWEEP_DIR and write SWEEP_DIR/report/report.md "
                       "with a table per configuration and figures.")
    r.add_argument("sweep_dir", metavar="SWEEP_DIR")
    r.add_argument("--metric", default="tracking_error", help="the metric to plot")
    r.add_argument("--force", action="store_true", help="overwrite an existing report")
    r.set_defaults(func=cmd_report)


def cmd_sweep(args: argparse.Namespace) -> int:
    from tracking.controllers import parse_controllers
    from tracking.core.errors import UserError
    from tracking.experiments.arguments import parse_sets, set_pairs, warn_unused
    from tracking.experiments.sweep import (
        SweepSpec,
        parse_grid,
        parse_names,
        parse_seeds,
        run_sweep,
    )
    from tracking.interfaces.cli import show_progress
    from tracking.plants import SIMULATORS

    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    if args.retry_failed and not args.resume:
        raise UserError("--retry-failed: goes with --resume")
    # names or module:Class plugins, as registered names (a plugin's --set namespace)
    controllers = parse_controllers(args.controllers)
    _, option_sets = parse_sets(args.set)
    fixed = set_pairs(args.set)
    grid = parse_grid(args.grid)
    sims = parse_names(args.sims, SIMULATORS, "--sims")
    for ns, values in parse_sets([f"{k}=1" for k, _ in grid])[1].items():  # swept keys
        option_sets.setdefault(ns, {}).update(values)
    warn_unused("sweep", option_sets, {*controllers, *sims, "safety"},
                f"--controllers {','.join(controllers)} --sims {','.join(sims)}")
    spec = SweepSpec(
        scenario=args.scenario, grid=grid, controllers=controllers, sims=sims,
        seeds=parse_seeds(args.seeds), noise=args.noise, fixed=fixed,
    )
    store = run_sweep(spec, args.out, backend=args.backend, workers=args.workers,
                      address=args.address, resume=args.resume,
                      retry_failed=args.retry_failed, progress=show_progress(args),
                      max_retries=args.max_retries)
    rows = store.ordered_rows()
    failed = [r for r in rows if r.get("status") != "ok"]
    if args.quiet:
        return 0
    print(f"{len(rows)} runs in {args.out} ({len(failed)} failed): runs.csv, runs.jsonl, "
          "aggregate.csv")
    for r in failed[:5]:
        print(f"  failed: {r['controller']}/{r['sim']} seed {r['seed']}: {r['error']}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from tracking.experiments.sweep.report import write_report

    path = write_report(args.sweep_dir, metric=args.metric, force=args.force)
    print(f"wrote {path}")
    return 0
