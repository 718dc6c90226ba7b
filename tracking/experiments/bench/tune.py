"""``tracking bench tune``: how long a tuning study takes (wall time, trials, runs)."""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

# The benchmark's search space per controller: the cost's weights and form, and the
# controller's own main settings.
SPACES = {
    "cec": ["cost.Q=1:100:log", "cost.q=0.1:100:log", "cost.R=0.01:10:log",
            "cost.heading=report,wrapped", "cec.horizon=5:20", "cec.margin=0.05:0.3"],
    "gpi": ["cost.Q=1:100:log", "cost.q=0.1:100:log", "cost.R=0.01:10:log",
            "cost.heading=report,wrapped"],
}


def register(sub) -> None:
    p = sub.add_parser("tune", help="wall time of a tuning study",
                       description="Run a tuning study (Optuna, TPE, median pruning) in a "
                       "temporary directory and print its wall time, finished and pruned "
                       "trials and runs per minute.")
    p.add_argument("--controller", default="cec", choices=sorted(SPACES))
    p.add_argument("--sim", default="kinematic")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--scenarios", default="lissajous,circle",
                   help="the training set (default: lissajous,circle)")
    p.add_argument("--seeds", default="0-4")
    p.add_argument("--space", action="append", default=None, metavar="KEY=LOW:HIGH[:log]",
                   help="the searched keys (default: the controller's space in this module)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--force", action="store_true")
    p.set_defaults(func=cmd)


def cmd(args: argparse.Namespace) -> int:
    from optuna.trial import TrialState

    from tracking.core.files import check_outputs, write_json_atomic
    from tracking.experiments.sweep import parse_seeds, read_rows
    from tracking.experiments.tune import TuneSpec, parse_space, run_study

    check_outputs({"--json": args.json}, args.force)
    space_items = args.space or SPACES[args.controller]
    spec = TuneSpec(controller=args.controller, space=parse_space(space_items),
                    scenarios=tuple(s.strip() for s in args.scenarios.split(",")),
                    sim=args.sim, seeds=parse_seeds(args.seeds))
    workers = args.workers or os.cpu_count() or 1
    print(f"tune study: {args.controller}/{args.sim}, {args.trials} trials, scenarios "
          f"{', '.join(spec.scenarios)}, {len(spec.seeds)} seeds, {workers} workers, "
          f"{os.cpu_count()} cores, backend {args.backend}")
    print("space: " + " ".join(space_items))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        study = run_study(spec, tmp, args.trials, backend=args.backend, workers=workers,
                          progress=False)
        wall = time.perf_counter() - t0
        runs = len(read_rows(Path(tmp) / "runs.jsonl"))
    states = [t.state for t in study.trials]
    result = {"controller": args.controller, "sim": args.sim, "trials": args.trials,
              "scenarios": list(spec.scenarios), "seeds": len(spec.seeds),
              "workers": workers, "cores": os.cpu_count(), "backend": args.backend,
              "space": space_items, "wall_s": wall, "runs": runs,
              "complete": states.count(TrialState.COMPLETE),
              "pruned": states.count(TrialState.PRUNED),
              "best_value": study.best_value, "best_params": study.best_params}
    print(f"wall time {wall:.1f} s ({wall / 60:.2f} min): {result['complete']} complete, "
          f"{result['pruned']} pruned, {runs} runs ({60 * runs / wall:.1f} runs/min)")
    print(f"best objective {study.best_value:.4g}: "
          + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                      for k, v in study.best_params.items()))
    if args.json:
        write_json_atomic(args.json, result)
    return 0
