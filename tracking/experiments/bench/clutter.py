"""``tracking bench cec --obstacles 2,10,30,100``: what CEC's step costs as the obstacles
multiply. For each count N the scenario's obstacles are replaced by N small ones (radius
0.08 m, spread over the arena, each leaving a 0.25 m passage to the others, the walls and
the start: :func:`tracking.problem.families.scatter`, seeded), and on the chosen plant:

* CEC noise on over the seeds: median and p99 controller ms per step over all steps, the
  ratio of the median to the first count's, position RMSE and collisions;
* GPI on the same runs: its position RMSE and the ratio CEC/GPI;
* the baseline with and without the safety filter (its default method): the filter's
  added median ms a step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracking.controllers import make_controller
from tracking.core.errors import UserError
from tracking.problem.families import scatter
from tracking.problem.scenario import Scenario, load_scenario

RADIUS = 0.08  # [m] the obstacles' radius, as in the issue's measurement
LAYOUT_SEED = 19  # the obstacles' placement


def parse_counts(text: str) -> list[int]:
    """``--obstacles 2,10,30,100`` as a list of counts (each 1..200)."""
    try:
        counts = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"--obstacles {text}: expected counts like 2,10,30,100") from None
    if not counts or any(not 1 <= n <= 200 for n in counts):
        raise UserError(f"--obstacles {text}: each count must be in 1..200")
    return counts


def cluttered(source: str, n: int, scenario_sets: dict[str, Any]) -> Scenario:
    """The scenario ``source`` (a built-in name or a file) with ``n`` small obstacles in
    place of its own (see the module)."""
    base = load_scenario(source, scenario_sets)
    rng = np.random.default_rng([LAYOUT_SEED, n])
    obstacles = scatter(rng, n, base.robot.start, radii=(RADIUS, RADIUS))
    if len(obstacles) < n:
        raise UserError(f"--obstacles {n}: only {len(obstacles)} fit in the arena")
    return load_scenario(source, {**scenario_sets, "arena.obstacles": obstacles})


def _runs(scenario: Scenario, controller: str, options: dict, safety: dict | None,
          seeds: int, sim: str, run_one) -> list:
    return [run_one(scenario, make_controller(controller, options, safety), True, seed, sim)
            for seed in range(seeds)]


def clutter_table(source: str, scenario_sets: dict[str, Any], options: dict,
                  counts: list[int], seeds: int, sim: str, run_one, plant) -> list[dict]:
    """One row of figures per obstacle count (see the module docstring); ``options``: the
    cec.* and gpi.* ``--set`` values by controller, ``run_one`` runs one (scenario,
    controller, noise, seed, sim), ``plant`` fits a scenario to ``sim``."""
    rows: list[dict] = []
    for n in counts:
        sc = plant(sim, cluttered(source, n, scenario_sets))
        cec = _runs(sc, "cec", options.get("cec", {}), None, seeds, sim, run_one)
        gpi = _runs(sc, "gpi", options.get("gpi", {}), None, seeds, sim, run_one)
        bare = _runs(sc, "baseline", {}, None, seeds, sim, run_one)
        filt = _runs(sc, "baseline", {}, {"filter": True}, seeds, sim, run_one)
        times = np.concatenate([r.step_times_s for r in cec]) * 1e3
        rmse = float(np.mean([r.metrics["position_rmse"] for r in cec]))
        gpi_rmse = float(np.mean([r.metrics["position_rmse"] for r in gpi]))
        f_ms = np.median(np.concatenate([r.step_times_s for r in filt])) * 1e3
        b_ms = np.median(np.concatenate([r.step_times_s for r in bare])) * 1e3
        row = {"obstacles": n, "cec_median_ms": float(np.median(times)),
               "cec_p99_ms": float(np.percentile(times, 99)), "cec_position_rmse": rmse,
               "cec_collisions": sum(r.metrics["collisions"] for r in cec),
               "cec_unslotted_steps": sum(r.controller_info["unslotted_steps"] for r in cec),
               "gpi_position_rmse": gpi_rmse, "rmse_ratio": rmse / gpi_rmse,
               "gpi_collisions": sum(r.metrics["collisions"] for r in gpi),
               "filter_ms": float(f_ms - b_ms),
               "filter_collisions": sum(r.metrics["collisions"] for r in filt)}
        row["median_ratio"] = row["cec_median_ms"] / rows[0]["cec_median_ms"] if rows else 1.0
        rows.append(row)
        print(_line(row), flush=True)
    return rows


HEADER = ("| obstacles | CEC median / p99 ms | × first count | CEC RMSE m | GPI RMSE m | "
          "CEC/GPI | collision steps CEC / GPI / baseline+filter | filter +ms |")


def _line(r: dict) -> str:
    return (f"| {r['obstacles']} | {r['cec_median_ms']:.2f} / {r['cec_p99_ms']:.1f} | "
            f"{r['median_ratio']:.2f} | {r['cec_position_rmse']:.3f} | "
            f"{r['gpi_position_rmse']:.3f} | {r['rmse_ratio']:.2f} | "
            f"{r['cec_collisions']} / {r['gpi_collisions']} / {r['filter_collisions']} | "
            f"{r['filter_ms']:+.2f} |")


__all__ = ["HEADER", "clutter_table", "cluttered", "parse_counts"]
