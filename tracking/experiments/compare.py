"""``tracking compare``'s figures: several controllers' runs on one scenario, seeds and
plant, side by side. The runs are the run loop's (:func:`tracking.experiments.run.run`);
means and 95 % confidence intervals over the seeds are the sweep's
(:func:`tracking.experiments.sweep.store.aggregate`), as is the table's layout."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from tracking.core.files import nulled_non_finite
from tracking.experiments.run import RunResult
from tracking.experiments.sweep.execute import METRIC_COLUMNS
from tracking.experiments.sweep.report import TABLE_METRICS, fmt, markdown_table
from tracking.experiments.sweep.store import aggregate, mean_ci

# The table's columns: the sweep report's, with the p99 step time beside the median.
COMPARE_METRICS = [
    *TABLE_METRICS[:6],
    ("step_time_ms.p99", "p99 ms/step", 3),
    *TABLE_METRICS[6:],
]


def _row(result: RunResult) -> dict[str, Any]:
    """A run as a sweep row: its metrics flattened (``step_time_ms.median``)."""
    row: dict[str, Any] = {"controller": result.controller, "sim": result.sim,
                           "noise": result.noise, "seed": result.seed, "status": "ok"}
    for name, value in result.metrics.items():
        if isinstance(value, dict):
            row.update({f"{name}.{k}": v for k, v in value.items()})
        else:
            row[name] = value
    return row


def summary(runs: Mapping[str, Sequence[RunResult]]) -> list[dict[str, Any]]:
    """Per controller (in ``runs``' order, keyed by the name it was asked by): the seeds'
    mean, standard deviation and 95 % CI of every metric and every counter."""
    out = []
    for name, results in runs.items():
        [rec] = aggregate([_row(r) for r in results], [])
        rec["controller"] = name
        keys = sorted({k for r in results for k in r.counters})
        rec["counters"] = {k: mean_ci([float(r.counters.get(k, 0)) for r in results])
                           for k in keys}
        out.append(rec)
    return out


def markdown(records: list[dict[str, Any]]) -> str:
    """The metrics side by side, one row per controller (mean ± 95 % CI over the seeds
    when there are several), the counters last."""
    table = markdown_table(records, [], COMPARE_METRICS).splitlines()
    lines = table[:2]
    lines[0] += " counters |"
    lines[1] += "---|"
    for rec, line in zip(records, table[2:], strict=True):
        counters = ", ".join(f"{k} {fmt(v, 1)}" for k, v in rec["counters"].items())
        lines.append(f"{line} {counters or '–'} |")
    return "\n".join(lines)


def to_json(runs: Mapping[str, Sequence[RunResult]], warnings: list[str]) -> dict[str, Any]:
    """The comparison file: the problem, every run's metrics as its result file gives
    them (docs/result-file.md), and the summary of :func:`summary`."""
    seed_runs = next(iter(runs.values()))
    first = seed_runs[0]
    data: dict[str, Any] = {
        "scenario": first.scenario.name,
        "scenario_fingerprint": first.scenario.fingerprint(),
        "robot_radius": first.scenario.robot.radius,
        "sim": first.sim,
        "noise": first.noise,
        "steps": first.steps,
        "seeds": [r.seed for r in seed_runs],
        "controllers": list(runs),
        "metric_columns": METRIC_COLUMNS,
        "runs": [{"controller": name, "seed": r.seed, "metrics": r.metrics,
                  "counters": r.counters, "controller_info": r.controller_info,
                  "wall_time_s": r.wall_time_s}
                 for name, results in runs.items() for r in results],
        "summary": summary(runs),
        "warnings": warnings,
    }
    data, found = nulled_non_finite(data)
    data["non_finite"] = found
    return data

