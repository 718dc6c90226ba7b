"""``tracking bench cec``: the project's CEC against the report's method, side by side;
``tracking bench cec-quality``: its tracking figures noise off and over noise seeds."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from tracking.controllers import make_controller
from tracking.controllers.cec_naive import NaiveCecController, NaiveCecOptions
from tracking.core.errors import UserError
from tracking.core.files import check_outputs, write_json_atomic
from tracking.experiments.arguments import add_problem_arguments, parse_sets, seed
from tracking.experiments.bench.clutter import HEADER, clutter_table, parse_counts
from tracking.experiments.run import RunResult, run
from tracking.plants import make_simulator, plant_scenario
from tracking.problem.scenario import Scenario, load_scenario

SIMS = ("kinematic", "mujoco")


def register(sub) -> None:
    p = sub.add_parser(
        "cec", help="CEC step time against the report's method (Opti rebuilt every step)",
        description="Run the report's CEC (a CasADi Opti problem rebuilt and solved with "
        "IPOPT at every step) and the project's CEC (built once, warm-started) on the same "
        "scenario, seed and noise; print median and p99 controller time per step for each "
        "and their ratio; then the project's CEC noise on over seeds 0..N-1 (--seeds), its "
        "median and p99 over all their steps, tracking_error and collisions. Timings are "
        "wall time of the controller call alone.")
    add_problem_arguments(p)
    p.add_argument("--sim", choices=SIMS, default="kinematic",
                   help="the plant (default: kinematic; mujoco: CEC plans with the "
                   "identified model)")
    p.add_argument("--seeds", type=int, default=5, help="noisy runs of the project's CEC, "
                   "seeds 0..N-1 (default: 5; 0: none)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the motion noise (default: 0)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=False,
                   help="motion noise (default: off, as in the report's timed runs)")
    p.add_argument("--json", metavar="PATH", help="write the figures here (naive_ms, fast_ms, "
                   "ratio, ...)")
    p.add_argument("--obstacles", metavar="N,N,...", help="instead: CEC's step time against "
                   "the obstacle count, the scenario's obstacles replaced by N small ones "
                   "(0.08 m) for each count, with GPI's position RMSE and the safety "
                   "filter's cost beside it (e.g. 2,10,30,100; --set gpi.* for GPI)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --json file")
    p.set_defaults(func=cmd_speed)

    q = sub.add_parser(
        "cec-quality", help="CEC tracking figures noise off and over noise seeds",
        description="Run the project's CEC noise off and then noise on for seeds 0..N-1 and "
        "print tracking_error, position_rmse, collisions, solver failures and step times.")
    add_problem_arguments(q)
    q.add_argument("--seeds", type=int, default=10, help="noise seeds 0..N-1 (default: 10)")
    q.add_argument("--json", metavar="PATH", help="write the figures here")
    q.add_argument("--force", action="store_true", help="overwrite an existing --json file")
    q.set_defaults(func=cmd_quality)


def _problem(args: argparse.Namespace, sim: str = "kinematic", allowed=("cec",)
             ) -> tuple[Scenario, dict[str, Any]]:
    scenario_sets, option_sets = parse_sets(args.set)
    unknown = set(option_sets) - set(allowed)
    if unknown:
        raise UserError(f"--set {sorted(unknown)[0]}.*: this benchmark takes scenario values "
                        f"and {', '.join(f'{a}.*' for a in allowed)} options only")
    scenario = plant_scenario(sim, load_scenario(args.scenario, scenario_sets))
    return scenario, option_sets.get("cec", {})


def _run(scenario: Scenario, controller, noise: bool, seed: int,
         sim_name: str = "kinematic") -> RunResult:
    sim = make_simulator(sim_name, scenario, noise=noise)
    try:
        return run(scenario, sim, controller, seed=seed)
    finally:
        sim.close()


def _figures(result: RunResult) -> dict[str, Any]:
    m = result.metrics
    controls_ok = bool(np.all(np.isfinite(result.controls)))
    return {"step_time_ms": m["step_time_ms"], "tracking_error": m["tracking_error"],
            "seed_error": m["seed_error"], "position_rmse": m["position_rmse"],
            "min_clearance": m["min_clearance"], "collisions": m["collisions"],
            "solver_failures": m["solver_failures"], "finite_controls": controls_ok}


def cmd_speed(args: argparse.Namespace) -> int:
    check_outputs({"--json": args.json}, args.force)
    if args.seeds < 0:
        raise UserError(f"--seeds {args.seeds}: must be >= 0")
    if args.obstacles:
        return _clutter(args)
    scenario, cec_options = _problem(args, args.sim)
    fast = make_controller("cec", cec_options)
    naive = NaiveCecController(NaiveCecOptions(horizon=fast.options.horizon))
    print(f"scenario {scenario.name} on {args.sim}, {scenario.steps} steps, noise "
          f"{'on' if args.noise else 'off'}, seed {args.seed}, horizon {fast.options.horizon}")
    print("running the report's method (Opti rebuilt every step, IPOPT) ...", flush=True)
    r_naive = _run(scenario, naive, args.noise, args.seed, args.sim)
    print(f"running the project's CEC (solver {fast.options.solver}, codegen "
          f"{fast.options.codegen}) ...", flush=True)
    r_fast = _run(scenario, fast, args.noise, args.seed, args.sim)
    tn, tf = r_naive.metrics["step_time_ms"], r_fast.metrics["step_time_ms"]
    ratio = tn["median"] / tf["median"]
    ratio_p99 = tn["p99"] / tf["p99"]
    print(f"{'':28s}{'median ms':>10s}{'p99 ms':>10s}{'tracking_error':>16s}"
          f"{'seed_error':>12s}{'collisions':>12s}{'failures':>10s}")
    for label, r in (("report's method (naive)", r_naive), ("project's CEC (fast)", r_fast)):
        m = r.metrics
        print(f"{label:28s}{m['step_time_ms']['median']:10.3f}{m['step_time_ms']['p99']:10.3f}"
              f"{m['tracking_error']:16.2f}{m['seed_error']:12.2f}{m['collisions']:12d}"
              f"{m['solver_failures']:10d}")
    print(f"ratio (median): {ratio:.1f}x   ratio (p99): {ratio_p99:.1f}x")
    noisy = _noisy(scenario, fast, args.seeds, args.sim)
    if noisy:
        print(f"project's CEC noise on, seeds 0..{args.seeds - 1}: median "
              f"{noisy['median_ms']:.3f} ms  p99 {noisy['p99_ms']:.3f} ms (all steps)  "
              f"tracking_error mean {noisy['tracking_error_mean']:.2f}  collisions "
              f"{noisy['collisions']}  solver_failures {noisy['solver_failures']}")
    if args.json:
        write_json_atomic(args.json, {
            "scenario": scenario.name, "sim": args.sim, "steps": scenario.steps,
            "noise": args.noise, "seed": args.seed,
            "cec_options": {k: getattr(fast.options, k)
                            for k in fast.options.__dataclass_fields__},
            "naive_ms": tn["median"], "naive_p99_ms": tn["p99"],
            "fast_ms": tf["median"], "fast_p99_ms": tf["p99"],
            "ratio": ratio, "ratio_p99": ratio_p99,
            "naive": _figures(r_naive), "fast": _figures(r_fast),
            "fast_controller_info": r_fast.controller_info, "noisy": noisy,
        })
    return 0


def _clutter(args: argparse.Namespace) -> int:
    """``--obstacles``: the table of :mod:`.clutter`, printed and written to ``--json``."""
    counts = parse_counts(args.obstacles)
    scenario_sets, option_sets = parse_sets(args.set)
    _problem(args, args.sim, ("cec", "gpi"))  # the same checks of the --set values
    seeds = max(args.seeds, 1)
    print(f"CEC against the obstacle count on {args.sim}: {args.scenario} with N small "
          f"obstacles, noise on, seeds 0..{seeds - 1}", flush=True)
    print(HEADER)
    print("|---|---|---|---|---|---|---|---|", flush=True)
    rows = clutter_table(args.scenario, scenario_sets, option_sets, counts, seeds,
                         args.sim, _run, plant_scenario)
    if args.json:
        write_json_atomic(args.json, {"scenario": args.scenario, "sim": args.sim,
                                      "seeds": list(range(seeds)), "rows": rows})
    return 0


def _noisy(scenario: Scenario, controller, seeds: int, sim: str) -> dict[str, Any] | None:
    """The controller noise on over seeds 0..seeds-1: the median and p99 of all their
    steps' times (so the rare slow steps of one seed show), tracking figures per seed."""
    if seeds == 0:
        return None
    runs = [_run(scenario, controller, True, seed, sim) for seed in range(seeds)]
    times = np.concatenate([r.step_times_s for r in runs]) * 1e3
    te = [r.metrics["tracking_error"] for r in runs]
    return {"seeds": list(range(seeds)), "median_ms": float(np.median(times)),
            "p99_ms": float(np.percentile(times, 99)),
            "run_medians_ms": [r.metrics["step_time_ms"]["median"] for r in runs],
            "run_p99s_ms": [r.metrics["step_time_ms"]["p99"] for r in runs],
            "tracking_error": te, "tracking_error_mean": float(np.mean(te)),
            "collisions": [r.metrics["collisions"] for r in runs],
            "solver_failures": [r.metrics["solver_failures"] for r in runs]}


def cmd_quality(args: argparse.Namespace) -> int:
    check_outputs({"--json": args.json}, args.force)
    if args.seeds < 1:
        raise UserError(f"--seeds {args.seeds}: must be >= 1")
    scenario, cec_options = _problem(args)
    controller = make_controller("cec", cec_options)
    off = _run(scenario, controller, False, 0)
    on = [_run(scenario, controller, True, seed) for seed in range(args.seeds)]
    te = np.array([r.metrics["tracking_error"] for r in on])
    rmse = np.array([r.metrics["position_rmse"] for r in on])
    cols = [r.metrics["collisions"] for r in on]
    fails = [r.metrics["solver_failures"] for r in on]
    nan = sum(int(np.count_nonzero(~np.isfinite(r.controls).all(axis=1))) for r in on)
    med = np.median([r.metrics["step_time_ms"]["median"] for r in on])
    p99 = np.median([r.metrics["step_time_ms"]["p99"] for r in on])
    m = off.metrics
    print(f"CEC on {scenario.name}, options: {controller.options}")
    print(f"noise off: tracking_error {m['tracking_error']:.2f}  position_rmse "
          f"{m['position_rmse']:.4f} m  seed_error {m['seed_error']:.2f}  collisions "
          f"{m['collisions']}  min_clearance {m['min_clearance']:.4f} m  solver_failures "
          f"{m['solver_failures']}  step median {m['step_time_ms']['median']:.3f} ms")
    print(f"noise on, seeds 0..{args.seeds - 1}: tracking_error mean {te.mean():.2f} "
          f"max {te.max():.2f}  position_rmse mean {rmse.mean():.4f} m  collisions {cols}  "
          f"solver_failures {fails}  NaN controls {nan}  step median {med:.3f} ms "
          f"(p99 {p99:.3f})")
    if args.json:
        write_json_atomic(args.json, {
            "scenario": scenario.name,
            "cec_options": {k: getattr(controller.options, k)
                            for k in controller.options.__dataclass_fields__},
            "noise_off": _figures(off),
            "noise_on": {"seeds": list(range(args.seeds)),
                         "tracking_error": te.tolist(), "tracking_error_mean": float(te.mean()),
                         "tracking_error_max": float(te.max()),
                         "position_rmse": rmse.tolist(), "collisions": cols,
                         "solver_failures": fails, "nan_controls": nan,
                         "step_median_ms": float(med), "step_p99_ms": float(p99)},
        })
    return 0
