"""``tracking bench sweep``: sweep throughput (runs per minute) at 1 and 2 workers."""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time


def register(sub) -> None:
    p = sub.add_parser("sweep", help="runs per minute of the local sweep backend",
                       description="Time the same sweep with 1 worker and with N workers, "
                       "alternating, and print runs per minute and the scaling efficiency.")
    p.add_argument("--controller", default=None,
                   help="controller to sweep (default: cec if available, else baseline)")
    p.add_argument("--sim", default="kinematic")
    p.add_argument("--runs", type=int, default=24, help="runs per timed sweep (seeds)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 2,
                   help="the parallel worker count compared with 1 (default: cores)")
    p.add_argument("--repeats", type=int, default=3, help="timed sweeps per worker count")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--force", action="store_true")
    p.set_defaults(func=cmd)


def cmd(args: argparse.Namespace) -> int:
    from tracking.controllers import CONTROLLERS
    from tracking.core.errors import UserError
    from tracking.core.files import check_outputs, write_json_atomic
    from tracking.experiments.sweep import SweepSpec, run_sweep

    check_outputs({"--json": args.json}, args.force)
    controller = args.controller or ("cec" if "cec" in CONTROLLERS else "baseline")
    if controller not in CONTROLLERS:
        raise UserError(f"--controller: unknown controller {controller!r}")
    if args.runs < 1 or args.repeats < 1 or args.workers < 1:
        raise UserError("--runs, --repeats and --workers must be >= 1")
    counts = sorted({1, args.workers})
    rates: dict[int, list[float]] = {w: [] for w in counts}
    print(f"sweep throughput: {controller}/{args.sim}, {args.runs} runs of the default "
          f"scenario per sweep, {args.repeats} repeats, {os.cpu_count()} cores, "
          f"backend {args.backend}")
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for w in counts:
                spec = SweepSpec(controllers=(controller,), sims=(args.sim,),
                                 seeds=tuple(range(rep * 1000, rep * 1000 + args.runs)))
                t0 = time.perf_counter()
                store = run_sweep(spec, f"{tmp}/{w}-{rep}", backend=args.backend,
                                  workers=w, progress=False)
                elapsed = time.perf_counter() - t0
                bad = sum(r["status"] != "ok" for r in store.rows.values())
                if bad:
                    raise UserError(f"{bad} runs failed in the benchmark sweep")
                rates[w].append(60.0 * args.runs / elapsed)
                print(f"  repeat {rep + 1}: {w} worker(s): {rates[w][-1]:.1f} runs/min")
    med = {w: statistics.median(v) for w, v in rates.items()}
    result = {"controller": controller, "sim": args.sim, "runs_per_sweep": args.runs,
              "cores": os.cpu_count(), "backend": args.backend,
              "runs_per_min": {str(w): med[w] for w in counts},
              "all_runs_per_min": {str(w): rates[w] for w in counts}}
    for w in counts:
        print(f"median: {w} worker(s): {med[w]:.1f} runs/min")
    if args.workers > 1:
        eff = med[args.workers] / (args.workers * med[1])
        result["scaling_efficiency"] = eff
        print(f"speed-up {med[args.workers] / med[1]:.2f}x with {args.workers} workers, "
              f"scaling efficiency {100 * eff:.0f} %")
    if args.json:
        write_json_atomic(args.json, result)
    return 0
