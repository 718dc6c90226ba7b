"""Regenerate the README's comparison: baseline vs CEC vs GPI, kinematic and MuJoCo,
on the default scenario with noise over 20 seeds (mean ± 95 % CI).

    python scripts/compare_controllers.py [--seeds 0-19] [--sims kinematic,mujoco]
        [--controllers baseline,cec,gpi] [--workers 2] [--out runs/compare] [--update-readme]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from _tables import machine, splice_readme

from tracking.controllers import CONTROLLERS
from tracking.experiments.sweep import SweepSpec, aggregate, parse_names, parse_seeds, run_sweep
from tracking.plants import SIMULATORS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--sims", default="kinematic,mujoco")
    ap.add_argument("--controllers", default="baseline,cec,gpi")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default="runs/compare")
    ap.add_argument("--update-readme", action="store_true")
    args = ap.parse_args()
    spec = SweepSpec(controllers=parse_names(args.controllers, CONTROLLERS, "--controllers"),
                     sims=parse_names(args.sims, SIMULATORS, "--sims"),
                     seeds=parse_seeds(args.seeds), noise=True)
    store = run_sweep(spec, args.out, workers=args.workers,
                      resume=(Path(args.out) / "sweep.json").exists())
    rows = store.ordered_rows()
    groups = [(None, a) for a in aggregate(rows, [])]
    lines = ["| controller | sim | tracking_error | seed_error | position RMSE [m] | "
             "min clearance [m] | runs with a collision | median ms/step | p99 ms/step | "
             "failures |", "|---|---|---|---|---|---|---|---|---|---|"]
    for label, a in groups:
        if label:
            a = dict(a, controller=label)
        m = a["metrics"]
        mine = [r for r in rows if r["controller"] == a["controller"] and r["sim"] == a["sim"]
                and r["status"] == "ok"]
        hit = sum(1 for r in mine if r["collisions"] > 0)
        worst_clear = min(r["min_clearance"] for r in mine)
        lines.append(
            f"| {a['controller']} | {a['sim']} | {_ci(m['tracking_error'])} | "
            f"{_ci(m['seed_error'])} | {_ci(m['position_rmse'], 3)} | {worst_clear:.3f} "
            f"(worst) | {hit}/{a['n']} | {m['step_time_ms.median']['mean']:.3f} | "
            f"{m['step_time_ms.p99']['mean']:.3f} | {m['solver_failures']['mean']:.2f} |")
    table = "\n".join(lines) + (
        f"\n\nMeasured by `python scripts/compare_controllers.py` ({machine()}): default "
        f"scenario, noise on, {len(spec.seeds)} seeds, mean ± 95 % CI.")
    print(table)
    if args.update_readme:
        splice_readme("compare", table)


def _ci(stat, digits=2):
    return f"{stat['mean']:.{digits}f} ± {stat['ci95']:.{digits}f}"


if __name__ == "__main__":
    main()
