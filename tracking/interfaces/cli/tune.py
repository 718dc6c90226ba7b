"""``tracking tune``: an Optuna study over ``--set`` keys, and ``tracking tune --report``."""

from __future__ import annotations

import argparse

RUN_ONLY = ("controller", "space", "trials", "out", "resume", "backend", "workers",
            "address", "scenarios", "seeds", "set", "sim", "prune_p", "sampler_seed",
            "max_retries")


def register(sub) -> None:
    from tracking.controllers import CONTROLLERS
    from tracking.plants import SIMULATORS

    p = sub.add_parser(
        "tune", help="tune settings with an Optuna study (TPE, pruning, resumable)",
        description="Search --space with Optuna's TPE sampler. Each trial runs every seed "
        "on every scenario through the sweep engine; its objective is the mean "
        "tracking_error plus a penalty per collision step larger than any collision-free "
        "run's error, so a colliding setting never wins. A trial is pruned on its first "
        "seeds when Optuna's Wilcoxon pruner finds it worse than the best trial. The study "
        "lives in OUT/study.db (or --storage) and continues with --resume after a stop, "
        "without repeating finished trials. "
        "`tracking tune --report OUT` shows the best trials, importances and figures.")
    p.add_argument("--controller", metavar="NAME|MODULE:CLASS",
                   help="the controller to tune (cec or gpi; any of "
                   f"{', '.join(sorted(CONTROLLERS))} or a module:Class plugin works)")
    p.add_argument("--sim", default="kinematic", choices=sorted(SIMULATORS),
                   help="the plant (default: kinematic)")
    p.add_argument("--space", action="append", default=[], metavar="KEY=LOW:HIGH[:log]",
                   help="a searched --set key: a range (integer for integer options), log "
                   "scale with :log, or a choice KEY=A,B,... (repeatable)")
    p.add_argument("--trials", type=int, help="finished (complete or pruned) trials to reach")
    p.add_argument("--scenarios", default="lissajous", metavar="NAME|PATH,...",
                   help="comma list of built-in scenarios or TOML files (default: lissajous)")
    p.add_argument("--seeds", default="0-4", help="seeds: N, N-M or a comma list "
                   "(default: 0-4)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=True,
                   help="motion noise on or off (default: on)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a value fixed for every run, e.g. --set cec.solver=ipopt (repeatable)")
    p.add_argument("--out", metavar="DIR", help="the study's directory (study.db, runs.jsonl)")
    p.add_argument("--storage", metavar="URL",
                   help="an Optuna storage URL to keep the study in (default: SQLite "
                   "OUT/study.db); several processes with their own --out may share one")
    p.add_argument("--study", default="tune", metavar="NAME",
                   help="the study's name in the storage (default: tune)")
    p.add_argument("--resume", action="store_true",
                   help="continue the study in OUT (or --storage) up to --trials")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local process pool (default) or a Ray cluster")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel runs (default: the machine's cores)")
    p.add_argument("--address", default=None,
                   help="with --backend ray: the cluster's address (default: start a local one)")
    p.add_argument("--max-retries", type=int, default=2, metavar="N",
                   help="run again a run whose worker process died, up to N times; then it "
                   "counts as a failed run naming the cause (default: 2)")
    p.add_argument("--prune-p", type=float, default=0.1, metavar="P",
                   help="p-value below which the Wilcoxon pruner stops a trial that is "
                   "worse than the best on the runs so far (default: 0.1; 0: no pruning)")
    p.add_argument("--sampler-seed", type=int, default=0, metavar="N",
                   help="seed of the TPE sampler (default: 0)")
    p.add_argument("--report", metavar="DIR",
                   help="show the study in DIR instead of running one; figures go to "
                   "DIR/report/")
    p.add_argument("--top", type=int, default=10, help="with --report: trials listed "
                   "(default: 10)")
    p.add_argument("--force", action="store_true",
                   help="with --report: overwrite figures already in DIR/report/")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.set_defaults(func=cmd_tune)


def cmd_tune(args: argparse.Namespace) -> int:
    from tracking.core.errors import UserError

    if args.report is not None:
        given = [f"--{k.replace('_', '-')}" for k in RUN_ONLY
                 if getattr(args, k) not in (None, False, [], _default(k))]
        if given:
            raise UserError(f"--report: shows a study; {', '.join(given)} would run one")
        return _report(args)
    missing = [f"--{k}" for k in ("controller", "trials", "out") if getattr(args, k) is None]
    if missing:
        raise UserError(f"{', '.join(missing)}: required to run a study (or use --report DIR)")
    if args.top != 10 or args.force:
        raise UserError("--top and --force go with --report")
    return _run(args)


def _default(key: str):
    return {"sim": "kinematic", "backend": "local", "scenarios": "lissajous", "seeds": "0-4",
            "prune_p": 0.1, "sampler_seed": 0, "max_retries": 2}.get(key)


def _run(args: argparse.Namespace) -> int:
    from tracking.controllers import controller_name
    from tracking.core.errors import UserError
    from tracking.experiments.arguments import set_pairs
    from tracking.experiments.sweep import parse_seeds
    from tracking.experiments.tune import TuneSpec, parse_space, run_study
    from tracking.experiments.tune.report import best_trials

    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    if not 0.0 <= args.prune_p < 1.0:
        raise UserError(f"--prune-p {args.prune_p}: must be in [0, 1)")
    controller = controller_name(args.controller)  # a plugin's --set namespace from here
    space = parse_space(args.space)
    fixed = set_pairs(args.set)
    scenarios = tuple(s.strip() for s in args.scenarios.split(",") if s.strip())
    if not scenarios:
        raise UserError("--scenarios: give at least one scenario")
    spec = TuneSpec(controller=controller, space=space, scenarios=scenarios,
                    sim=args.sim, seeds=parse_seeds(args.seeds), noise=args.noise,
                    fixed=fixed, sampler_seed=args.sampler_seed)
    study = run_study(spec, args.out, args.trials, storage=args.storage,
                      study_name=args.study, backend=args.backend, workers=args.workers,
                      address=args.address, resume=args.resume,
                      prune_p=args.prune_p, progress=not args.quiet,
                      max_retries=args.max_retries)
    if not args.quiet:
        best = best_trials(study, 1)
        if best:
            b = best[0]
            params = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                               for k, v in b.params.items())
            print(f"best of {len(study.trials)} trials: trial {b.number}, objective "
                  f"{b.value:.4g} ({params}); `tracking tune --report {args.out}` for more")
        else:
            print(f"{len(study.trials)} trials, none complete")
    return 0


def _report(args: argparse.Namespace) -> int:
    from tracking.core.errors import UserError
    from tracking.experiments.tune.report import load_study, summary, write_figures

    if args.top < 1:
        raise UserError(f"--top {args.top}: must be >= 1")
    study = load_study(args.report, args.storage, args.study)
    text = summary(study, args.top)
    figures = write_figures(study, args.report, force=args.force)
    if not args.quiet:
        print(text)
        if figures:
            print("figures: " + ", ".join(str(f) for f in figures))
    return 0
