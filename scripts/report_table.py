"""Regenerate the README's reproduction of the source report's CEC parameter table.

Every row is the built-in `report` scenario (the report's cost and problem) with the
row's γ, q, Q and R. Noise off: each row once (horizon 10, no safety margin, IPOPT, as the
report), with the report's printed "final error" beside our `seed_error`, and our
`tracking_error`.
Noise on: the same rows over 20 seeds (mean ± 95 % CI), judged by both figures.

    python scripts/report_table.py [--seeds 0-19] [--workers 2] [--out runs/report_table]
                                   [--update-readme]
"""

from __future__ import annotations

import argparse

from _tables import machine, splice_readme

from tracking.experiments.sweep import SweepSpec, aggregate, parse_seeds, run_sweep

# (gamma, q, Q, R, noise, the report's printed final error, its average ms per step)
ROWS = [
    (1.0, 1, 1, 1, False, 132.24, 68.6),
    (0.9, 1, 1, 1, False, 111.27, 69.1),
    (0.8, 1, 1, 1, False, 118.80, 70.4),
    (0.9, 1, 10, 1, False, 112.34, 72.0),
    (0.9, 10, 10, 1, False, 110.57, 70.9),
    (0.9, 20, 10, 1, False, 108.97, 71.5),
    (0.9, 20, 10, 10, False, 110.24, 68.9),
    (0.9, 20, 10, 5, False, 105.56, 69.9),
    (0.9, 20, 10, 2, False, 108.16, 70.3),
    (0.9, 40, 20, 2, False, 108.90, 72.1),
    (0.9, 10, 10, 10, True, 115.91, 68.8),
]
# The report's method: no margin, no chance tightening, its Euclidean terminal cost (the
# project's additions off).
REPORT_CEC = (("cec.horizon", 10), ("cec.margin", 0.0), ("cec.chance_eps", 0.0),
              ("cec.solver", "ipopt"), ("cec.cost_to_go", "euclidean"))


def spec_for(row, seeds, noise):
    gamma, q, Q, R = row[:4]
    fixed = (("cost.gamma", gamma), ("cost.q", q), ("cost.Q", Q), ("cost.R", R), *REPORT_CEC)
    return SweepSpec(scenario="report", controllers=("cec",), seeds=seeds, noise=noise,
                     fixed=fixed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default="runs/report_table")
    ap.add_argument("--update-readme", action="store_true")
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)

    off_lines = ["| γ | q | Q | R | report's final error | our seed_error | diff | "
                 "our tracking_error | collisions | report ms/step | our ms/step (median) |",
                 "|---|---|---|---|---|---|---|---|---|---|---|"]
    on_lines = ["| γ | q | Q | R | seed_error | tracking_error | position RMSE [m] | "
                "collisions (mean) | runs with a collision | solver failures |",
                "|---|---|---|---|---|---|---|---|---|---|"]
    for i, row in enumerate(ROWS):
        gamma, q, Q, R, noise, printed, ms = row
        store = run_sweep(spec_for(row, (0,), noise), f"{args.out}/row{i}-single",
                          workers=1, resume=_exists(f"{args.out}/row{i}-single"),
                          progress=False)
        r = store.ordered_rows()[0]
        diff = 100.0 * (r["seed_error"] - printed) / printed
        tag = " (noise on, seed 0)" if noise else ""
        off_lines.append(
            f"| {gamma:g} | {q:g} | {Q:g}I | {R:g}I | {printed:.2f}{tag} | {r['seed_error']:.2f} "
            f"| {diff:+.2f} % | {r['tracking_error']:.2f} | {r['collisions']} | {ms:.1f} | "
            f"{r['step_time_ms.median']:.2f} |")
        sweep_dir = f"{args.out}/row{i}-noise"
        store = run_sweep(spec_for(row, seeds, True), sweep_dir, workers=args.workers,
                          resume=_exists(sweep_dir), progress=True)
        rows = store.ordered_rows()
        a = aggregate(rows, [])[0]
        m = a["metrics"]
        hit = sum(1 for x in rows if x["status"] == "ok" and x["collisions"] > 0)
        on_lines.append(
            f"| {gamma:g} | {q:g} | {Q:g}I | {R:g}I | {_ci(m['seed_error'])} | "
            f"{_ci(m['tracking_error'])} | {_ci(m['position_rmse'], 3)} | "
            f"{m['collisions']['mean']:.2f} | {hit}/{a['n']} | "
            f"{m['solver_failures']['mean']:.2f} |")
    where = f"Measured by `python scripts/report_table.py` ({machine()})"
    off = "\n".join(off_lines) + (
        f"\n\n{where}: one run per row, noise off except the report's last row (noise on, "
        "seed 0). Collisions are steps with negative clearance: with no margin the plan may "
        "graze an obstacle.")
    on = "\n".join(on_lines) + (
        f"\n\n{where}: {len(seeds)} seeds, mean ± 95 % CI. With no safety margin (the "
        "report's formulation) noise pushes the robot into obstacles in most seeds; the "
        "project's default `cec.margin` = 0.15 m has none (see the comparison below).")
    print(off, "\n", on, sep="\n")
    if args.update_readme:
        splice_readme("report-table", off)
        splice_readme("report-table-noise", on)


def _ci(stat, digits=2):
    return f"{stat['mean']:.{digits}f} ± {stat['ci95']:.{digits}f}"


def _exists(path):
    from pathlib import Path

    return (Path(path) / "sweep.json").exists()


if __name__ == "__main__":
    main()
