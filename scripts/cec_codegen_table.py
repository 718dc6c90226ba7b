"""Measure CEC's solvers side by side on the default scenario, both plants: each variant
(solver, cec.codegen) noise off (seed 0), then noisy seeds 0-4, the variants interleaved
run by run in one process. Prints one line per run and the README's table (median / p99
controller ms per step, tracking_error, collisions, rescues) as Markdown.

    python scripts/cec_codegen_table.py [--seeds 5] [--json PATH]

A compiled variant's first build is paid once and cached (tracking/controllers/cec/compiled.py);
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

VARIANTS = {
    "kinematic": [{"solver": "sqp", "codegen": "off"}, {"solver": "fatrop", "codegen": "off"},
                  {"solver": "fatrop", "codegen": "on"}],
    "mujoco": [{"solver": "ipopt", "codegen": "off"}, {"solver": "fatrop", "codegen": "off"},
               {"solver": "fatrop", "codegen": "auto"}],
}


def _label(v: dict) -> str:
    extra = "".join(f", {k}={x}" for k, x in v.items() if k not in ("solver", "codegen"))
    return f"{v['solver']}, codegen={v['codegen']}{extra}"


def measure(plant: str, seeds: int, variants: dict | None = None) -> dict:
    """Each variant of ``variants`` (VARIANTS by default) on ``plant``, interleaved."""
    variants = VARIANTS if variants is None else variants
    sc = plant_scenario(plant, load_scenario("lissajous"))
    sim = make_simulator(plant, sc, noise=False)
    model = sim.prediction_model()
    sim.close()
    for v in variants[plant]:
        t = time.perf_counter()
        solvers = build_solvers(sc, CecOptions(**v), model)
        _ = solvers.rescue_solver
        print(f"{plant} {_label(v)}: build {time.perf_counter() - t:.1f} s, compiled "
              f"{solvers.compiled}", flush=True)
    res: dict = {_label(v): [] for v in variants[plant]}
    for noise, seed in [(False, 0)] + [(True, k) for k in range(seeds)]:
        for v in variants[plant]:
            sim = make_simulator(plant, sc, noise=noise)
            r = run(sc, sim, make_controller("cec", v), seed=seed)
            sim.close()
            m, info = r.metrics, r.controller_info
            res[_label(v)].append({"noise": noise, "seed": seed, "te": m["tracking_error"],
                                   "col": m["collisions"], "rescues": info["rescues"],
                                   "times": (r.step_times_s * 1e3).tolist()})
            print(plant, _label(v), "noisy" if noise else "noise off", seed,
                  f"{m['step_time_ms']['median']:.3f} / {m['step_time_ms']['p99']:.2f} ms",
                  f"{m['tracking_error']:.3f}", m["collisions"], info["rescues"], flush=True)
    return res


def rows(plant: str, res: dict) -> list[str]:
    out = []
    base = None
    for label, runs in res.items():
        cells = []
        for noisy in (False, True):
            sel = [r for r in runs if r["noise"] == noisy]
            times = np.concatenate([r["times"] for r in sel])
            cells.append((np.median(times), np.percentile(times, 99),
                          np.mean([r["te"] for r in sel]), sum(r["col"] for r in sel),
                          sum(r["rescues"] for r in sel)))
        (m0, p0, e0, c0, _), (m1, p1, e1, c1, r1) = cells
        base = base or m1
        out.append(f"| {plant} | {label} | {m0:.2f} / {p0:.1f} | {m1:.2f} / {p1:.1f} | "
                   f"{base / m1:.1f}x | {e0:.2f} / {e1:.2f} | {c0} / {c1} | {r1} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    report({plant: measure(plant, args.seeds) for plant in ("kinematic", "mujoco")},
           args.json)


def report(results: dict, json_path: str | None) -> None:
    """Print the Markdown table of ``results`` (plant -> :func:`measure`'s), and write
    them to ``json_path`` if given."""
    print("| plant | solver | noise off: median / p99 ms | noisy seeds, all steps | "
          "speed-up (noisy median) | tracking_error off / noisy mean | collisions | "
          "rescues (noisy) |")
    print("|---|---|---|---|---|---|---|---|")
    for plant, res in results.items():
        print("\n".join(rows(plant, res)))
    if json_path:
        with open(json_path, "w") as fh:
            json.dump(results, fh)


if __name__ == "__main__":
    main()
