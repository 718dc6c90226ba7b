"""Measure CEC with its NLP functions interpreted (`cec.codegen=off`, the default) and
compiled (`cec.codegen=auto`) side by side on the default scenario, both plants: noise off
(seed 0), then noisy seeds 0-4, the two variants interleaved run by run in one process.
Prints one line per run and the README's table (median / p99 controller ms per step,
tracking_error, collisions) as Markdown.

    python scripts/cec_codegen_table.py [--seeds 5] [--json PATH]

The first compile of a problem is paid once and cached (tracking/controllers/cec/compiled.py);
its time is printed.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from tracking.controllers import make_controller
from tracking.controllers.cec import CecOptions, build_solvers
from tracking.experiments.run import run
from tracking.plants import make_simulator, plant_scenario
from tracking.problem.scenario import load_scenario


def measure(plant: str, seeds: int) -> dict:
    sc = plant_scenario(plant, load_scenario("lissajous"))
    sim = make_simulator(plant, sc, noise=False)
    model = sim.prediction_model()
    sim.close()
    t = time.perf_counter()
    solvers = build_solvers(sc, CecOptions(codegen="auto"), model)
    _ = solvers.rescue_solver
    print(f"{plant}: build with codegen=auto {time.perf_counter() - t:.1f} s", flush=True)
    res: dict = {"off": [], "auto": []}
    for noise, seed in [(False, 0)] + [(True, k) for k in range(seeds)]:
        for cg in ("off", "auto"):
            sim = make_simulator(plant, sc, noise=noise)
            r = run(sc, sim, make_controller("cec", {"codegen": cg}), seed=seed)
            sim.close()
            m = r.metrics
            res[cg].append({"noise": noise, "seed": seed, "te": m["tracking_error"],
                            "col": m["collisions"], "times": (r.step_times_s * 1e3).tolist()})
            print(plant, cg, "noisy" if noise else "noise off", seed,
                  f"{m['step_time_ms']['median']:.3f} / {m['step_time_ms']['p99']:.2f} ms",
                  f"{m['tracking_error']:.3f}", m["collisions"], flush=True)
    return res


def rows(plant: str, res: dict) -> list[str]:
    out = []
    for label, noisy in (("noise off", False), ("noisy seeds, all steps", True)):
        cells = []
        for cg in ("off", "auto"):
            runs = [r for r in res[cg] if r["noise"] == noisy]
            times = np.concatenate([r["times"] for r in runs])
            cells.append((np.median(times), np.percentile(times, 99),
                          np.mean([r["te"] for r in runs]), sum(r["col"] for r in runs)))
        (m0, p0, e0, c0), (m1, p1, e1, c1) = cells
        out.append(f"| {plant}, {label} | {m0:.2f} / {p0:.1f} | {m1:.2f} / {p1:.1f} | "
                   f"{m0 / m1:.2f}x / {p0 / p1:.2f}x | {e0:.2f} / {e1:.2f} | {c0} / {c1} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    results = {plant: measure(plant, args.seeds) for plant in ("kinematic", "mujoco")}
    print("| | interpreted (median / p99 ms) | compiled | ratio | tracking_error | collisions |")
    print("|---|---|---|---|---|---|")
    for plant, res in results.items():
        print("\n".join(rows(plant, res)))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh)


if __name__ == "__main__":
    main()
