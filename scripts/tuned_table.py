"""Regenerate the README's before/after table of the tuned defaults: CEC and GPI with the
defaults as they were before tuning (the report's cost weights and form, and the
controllers' previous options) against the built-in defaults now, on the default
scenario and on the held-out generated scenarios, both plants, noise on.

    python scripts/tuned_table.py [--default-seeds 0-19] [--held-out-seeds 0-4]
        [--controllers cec,gpi] [--sims kinematic,mujoco] [--workers 2] [--update-readme]
        [--set KEY=VALUE ...]   (for both sides, e.g. time.duration=10 for a quick check)

The held-out set is the regression set's second half (gen-11-015 ... gen-11-029); the
tuning studies saw the default scenario and the first half only.
"""

from __future__ import annotations

import argparse
import statistics

from _tables import ROOT, machine, splice_readme

from tracking.experiments.arguments import set_pairs
from tracking.experiments.bench.safety import SafetyBench, run_tasks, scenario_files
from tracking.experiments.sweep import parse_seeds

# The defaults before tuning, as --set items: the report's cost (the built-in `report`
# scenario's) and the controllers' options of the time.
BEFORE = (
    ("cost.Q", 10.0), ("cost.q", 10.0), ("cost.R", 1.0), ("cost.gamma", 0.9),
    ("cost.heading", "report"),
    ("cec.horizon", 10), ("cec.margin", 0.15), ("cec.chance_eps", 0.0),
    ("cec.cost_to_go", "euclidean"), ("gpi.margin", 0.0),
)
HELD_OUT = slice(15, None)  # the regression set's files 15..29


def measure(scenarios: list[str], controllers: tuple[str, ...], sims: tuple[str, ...],
            seeds: tuple[int, ...], fixed: tuple, workers: int) -> dict:
    """(controller, sim) -> mean tracking_error, runs with a collision, runs, failed."""
    fixed = tuple((k, v) for k, v in fixed
                  if k.split(".")[0] not in ("cec", "gpi") or k.split(".")[0] in controllers)
    bench = SafetyBench(tuple(scenarios), controllers, sims, seeds, ("off",), True, fixed)
    bench.validate()
    rows = run_tasks(bench.tasks(), workers=workers)
    out = {}
    for ctrl in controllers:
        for sim in sims:
            mine = [r for r in rows if r["controller"] == ctrl and r["sim"] == sim]
            ok = [r for r in mine if r.get("status") == "ok"]
            out[ctrl, sim] = {
                "te": statistics.fmean(float(r["tracking_error"]) for r in ok) if ok else None,
                "hit": sum(int(r["collisions"]) > 0 for r in ok), "runs": len(mine),
                "failed": len(mine) - len(ok)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--default-seeds", default="0-19")
    ap.add_argument("--held-out-seeds", default="0-4")
    ap.add_argument("--controllers", default="cec,gpi")
    ap.add_argument("--sims", default="kinematic,mujoco")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--update-readme", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    fixed = set_pairs(args.set)
    controllers = tuple(args.controllers.split(","))
    sims = tuple(args.sims.split(","))
    held_out = scenario_files(ROOT / "tracking" / "scenarios" / "generated")[HELD_OUT]
    sets = [("default scenario", ["lissajous"], parse_seeds(args.default_seeds)),
            (f"held-out generated ({len(held_out)})", held_out,
             parse_seeds(args.held_out_seeds))]
    head = ["scenarios", "seeds", "plant", "controller", "tracking_error before",
            "after", "after / before", "runs with a collision before", "after"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, files, seeds in sets:
        before = measure(files, controllers, sims, tuple(seeds), BEFORE + fixed, args.workers)
        after = measure(files, controllers, sims, tuple(seeds), fixed, args.workers)
        for sim in sims:
            for ctrl in controllers:
                b, a = before[ctrl, sim], after[ctrl, sim]
                ratio = (f"{a['te'] / b['te']:.2f}" if a["te"] is not None and b["te"]
                         else "–")
                lines.append("| " + " | ".join([
                    label, f"{seeds[0]}–{seeds[-1]}", sim, ctrl, _f(b["te"]), _f(a["te"]),
                    ratio, _hits(b), _hits(a)]) + " |")
    before_items = ", ".join(f"{k}={v}" for k, v in BEFORE)
    if fixed:
        before_items += "; both: " + ", ".join(f"{k}={v}" for k, v in fixed)
    text = "\n".join(lines) + (
        f"\n\nMeasured by `python scripts/tuned_table.py` ({machine()}; noise on). Before: "
        f"`{before_items}`; after: the built-in defaults.")
    print(text)
    if args.update_readme:
        splice_readme("tuned", text)


def _f(v) -> str:
    return "–" if v is None else f"{v:.1f}"


def _hits(m: dict) -> str:
    failed = f" ({m['failed']} failed)" if m["failed"] else ""
    return f"{m['hit']}/{m['runs']}{failed}"


if __name__ == "__main__":
    main()
