"""``tracking bench gpi``: the GPI solve (time, peak memory, grid) and GPI vs CEC vs the
baseline over seeds, side by side in one run.

The solve runs in a child process (``tracking gpi solve``) so that its peak memory is
the whole process's resident set, measured by the operating system, not an estimate.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TARGETS = {"solve_time_s": 120.0, "peak_memory_gb": 4.0, "min_states": 2_000_000,
           "min_controls": 60, "online_ms": 1.0, "tracking_error": 60.0, "vs_cec": 1.2}


def register(sub) -> None:
    from tracking.experiments.arguments import add_problem_arguments

    p = sub.add_parser("gpi", help="GPI solve figures and GPI vs CEC vs baseline",
                       description="Solve the GPI problem (in a child process: time and peak "
                       "memory), then run baseline, GPI (look-ahead and stored policy) and CEC "
                       "(when registered) on the same seeds with noise on, and print the "
                       "comparison and the issue's targets.")
    add_problem_arguments(p)
    p.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default: 10)")
    p.add_argument("--solves", type=int, default=3,
                   help="timed solves, the median is reported (default: 3)")
    p.add_argument("--policy", metavar="PATH",
                   help="use this policy file instead of solving (no solve figures)")
    p.add_argument("--scaling", action="store_true",
                   help="also solve smaller grids and print peak memory against grid size")
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    p.add_argument("--force", action="store_true", help="overwrite --json")
    p.set_defaults(func=cmd_bench)


def _solve_child(scenario: str, sets: list[str], out: Path) -> dict[str, Any]:
    """Run `tracking gpi solve` in a fresh process; its wall time and peak RSS."""
    cmd = [sys.executable, "-m", "tracking", "gpi", "solve", "--scenario", scenario,
           "--out", str(out), "--force", "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        from tracking.core.errors import UserError

        raise UserError(f"gpi solve failed: {proc.stderr.strip().splitlines()[-1:]}")
    with np_load(out) as z:
        info = json.loads(str(z["info"]))
    return {"wall_s": wall, "solve_time_s": info["total_time_s"],
            "iteration_time_s": info["solve_time_s"], "build_time_s": info["build_time_s"],
            "peak_rss_gb": info["peak_rss_bytes"] / 1e9, "iterations": info["iterations"],
            "eval_sweeps": info["eval_sweeps"], "residual": info["residual"],
            "residuals": info["residuals"], "n_states": info["n_states"],
            "n_controls": info["n_controls"], "converged": info["converged"]}


def np_load(path):
    import numpy as np

    return np.load(path, allow_pickle=False)


def _runs(name: str, options: dict[str, Any] | None, scenario, seeds: int) -> dict[str, Any]:
    from tracking.controllers import make_controller
    from tracking.experiments.run import run
    from tracking.plants import make_simulator

    rows = []
    for seed in range(seeds):
        ctrl = make_controller(name, options)
        sim = make_simulator("kinematic", scenario, noise=True)
        try:
            r = run(scenario, sim, ctrl, seed=seed)
        finally:
            sim.close()
        m = r.metrics
        rows.append({"seed": seed, "tracking_error": m["tracking_error"],
                     "collisions": m["collisions"], "min_clearance": m["min_clearance"],
                     "step_ms_median": m["step_time_ms"]["median"],
                     "step_ms_p99": m["step_time_ms"]["p99"],
                     "solver_failures": m["solver_failures"]})
    te = [r["tracking_error"] for r in rows]
    return {"seeds": rows, "mean_tracking_error": statistics.fmean(te),
            "median_tracking_error": statistics.median(te), "max_tracking_error": max(te),
            "collisions": sum(r["collisions"] for r in rows),
            "seeds_with_collisions": sum(r["collisions"] > 0 for r in rows),
            "min_clearance": min(r["min_clearance"] for r in rows),
            "step_ms_median": statistics.median(r["step_ms_median"] for r in rows),
            "step_ms_p99": statistics.median(r["step_ms_p99"] for r in rows),
            "step_ms_p99_max": max(r["step_ms_p99"] for r in rows),
            "solver_failures": sum(r["solver_failures"] for r in rows)}


def cmd_bench(args: argparse.Namespace) -> int:
    from tracking.controllers import CONTROLLERS
    from tracking.core.errors import UserError
    from tracking.core.files import check_outputs, write_json_atomic
    from tracking.experiments.arguments import parse_sets
    from tracking.problem.scenario import load_scenario

    if args.seeds < 1 or args.solves < 1:
        raise UserError("--seeds and --solves must be >= 1")
    check_outputs({"--json": args.json}, args.force)
    scenario_sets, option_sets = parse_sets(args.set)
    scenario = load_scenario(args.scenario, scenario_sets)
    gpi_sets = [s for s in args.set if s.strip().startswith("gpi.")]
    other_sets = [s for s in args.set if not s.strip().startswith("gpi.")]
    result: dict[str, Any] = {"scenario": scenario.name, "fingerprint": scenario.fingerprint(),
                              "seeds": args.seeds, "noise": True, "targets": TARGETS}
    with tempfile.TemporaryDirectory() as tmp:
        policy = args.policy
        if policy is None:
            policy = str(Path(tmp) / "policy.npz")
            solves = []
            for i in range(args.solves):
                s = _solve_child(args.scenario, args.set, Path(policy))
                solves.append(s)
                print(f"solve {i + 1}/{args.solves}: {s['solve_time_s']:.1f} s (build "
                      f"{s['build_time_s']:.1f} s + iterations {s['iteration_time_s']:.1f} s), "
                      f"peak RSS "
                      f"{s['peak_rss_gb']:.2f} GB, {s['iterations']} improvements + "
                      f"{s['eval_sweeps']} evaluation sweeps, residual {s['residual']:.2g}",
                      flush=True)
            med = {k: statistics.median(s[k] for s in solves)
                   for k in ("solve_time_s", "peak_rss_gb", "wall_s")}
            result["solve"] = {"runs": solves, **{f"median_{k}": v for k, v in med.items()}}
            print(f"grid: {solves[0]['n_states']:,} (t, e) states, {solves[0]['n_controls']} "
                  f"controls; median solve {med['solve_time_s']:.1f} s (process wall "
                  f"{med['wall_s']:.1f} s), median peak RSS {med['peak_rss_gb']:.2f} GB")
        if args.scaling:
            result["scaling"] = _scaling(args.scenario, other_sets, gpi_sets, Path(tmp))

        gpi_opts = dict(option_sets.get("gpi", {}), policy=policy)
        table = {"baseline": _runs("baseline", option_sets.get("baseline"), scenario,
                                   args.seeds)}
        table["gpi"] = _runs("gpi", gpi_opts, scenario, args.seeds)
        table["gpi (stored policy)"] = _runs("gpi", dict(gpi_opts, online="policy"),
                                             scenario, args.seeds)
        if "cec" in CONTROLLERS:
            table["cec"] = _runs("cec", option_sets.get("cec"), scenario, args.seeds)
        else:
            print("cec: not registered in this tree (tracking.controllers.CONTROLLERS); the "
                  "GPI/CEC ratio is NOT measured", flush=True)
    result["controllers"] = table
    _print_table(table, args.seeds)
    result["checks"] = _checks(result, table)
    for line in result["checks"]["lines"]:
        print(line)
    if args.json:
        write_json_atomic(args.json, result)
    return 0


def _scaling(scenario: str, sets: list[str], gpi_sets: list[str], tmp: Path) -> list[dict]:
    """Peak memory and solve time of smaller grids (n_xy, n_theta scaled down)."""
    rows = []
    for n_xy, n_th in ((15, 10), (21, 14), (25, 18)):
        s = _solve_child(scenario, [*sets, *gpi_sets, f"gpi.n_xy={n_xy}",
                                    f"gpi.n_theta={n_th}"], tmp / f"s{n_xy}.npz")
        rows.append({"n_xy": n_xy, "n_theta": n_th, **{k: s[k] for k in (
            "n_states", "solve_time_s", "peak_rss_gb")}})
        print(f"scaling: n_xy={n_xy} n_theta={n_th}: {s['n_states']:,} states, "
              f"{s['solve_time_s']:.1f} s, peak RSS {s['peak_rss_gb']:.2f} GB", flush=True)
    return rows


def _print_table(table: dict[str, dict], seeds: int) -> None:
    print(f"\nnoise on, seeds 0-{seeds - 1}, kinematic simulator")
    head = (f"{'controller':22s} {'mean TE':>8s} {'median':>8s} {'max':>8s} {'collisions':>10s} "
            f"{'min clear':>9s} {'ms/step':>8s} {'p99 ms':>7s} {'fails':>5s}")
    print("(ms/step: median over seeds of each run's median; p99 ms: median of the runs' p99)")
    print(head)
    print("-" * len(head))
    for name, r in table.items():
        print(f"{name:22s} {r['mean_tracking_error']:8.2f} {r['median_tracking_error']:8.2f} "
              f"{r['max_tracking_error']:8.2f} {r['collisions']:5d} ({r['seeds_with_collisions']}"
              f" s) {r['min_clearance']:9.3f} {r['step_ms_median']:8.3f} {r['step_ms_p99']:7.3f} "
              f"{r['solver_failures']:5d}")
    print()


def _checks(result: dict, table: dict) -> dict[str, Any]:
    g = table["gpi"]
    lines, ok = [], {}

    def check(key: str, passed: bool | None, text: str) -> None:
        ok[key] = passed
        mark = "n/a " if passed is None else ("PASS" if passed else "FAIL")
        lines.append(f"[{mark}] {text}")

    solve = result.get("solve")
    if solve:
        s0 = solve["runs"][0]
        check("solve_time", solve["median_solve_time_s"] <= TARGETS["solve_time_s"],
              f"solve time {solve['median_solve_time_s']:.1f} s <= 120 s")
        check("memory", solve["median_peak_rss_gb"] <= TARGETS["peak_memory_gb"],
              f"peak memory {solve['median_peak_rss_gb']:.2f} GB <= 4 GB")
        check("grid", s0["n_states"] >= TARGETS["min_states"]
              and s0["n_controls"] >= TARGETS["min_controls"],
              f"grid {s0['n_states']:,} states >= 2,000,000 and {s0['n_controls']} controls "
              ">= 60")
    check("online", g["step_ms_median"] <= TARGETS["online_ms"],
          f"online control median {g['step_ms_median']:.3f} ms/step <= 1 ms (median p99 "
          f"{g['step_ms_p99']:.3f} ms, worst seed's p99 {g['step_ms_p99_max']:.3f} ms)")
    check("collisions", g["seeds_with_collisions"] == 0,
          f"collisions: {g['collisions']} in {g['seeds_with_collisions']} seeds (want 0)")
    check("tracking_error", g["mean_tracking_error"] <= TARGETS["tracking_error"],
          f"mean tracking_error {g['mean_tracking_error']:.2f} <= 60")
    if "cec" in table:
        ratio = g["mean_tracking_error"] / table["cec"]["mean_tracking_error"]
        check("vs_cec", ratio <= TARGETS["vs_cec"], f"GPI / CEC mean tracking_error "
              f"{ratio:.3f} <= 1.2 (CEC {table['cec']['mean_tracking_error']:.2f})")
    else:
        check("vs_cec", None, "GPI / CEC ratio: cec not registered, not measured")
    return {"passed": ok, "lines": lines}


__all__ = ["register"]
