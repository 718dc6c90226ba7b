"""The safety benchmark: controllers × plants × safety filter settings (off, or a filter
by its ``safety.method``: probability, kernel, sampled) over a set of scenarios and seeds,
on the sweep engine's workers (a local process pool or Ray).

For each controller, plant and filter setting it reports the runs with a collision, the
collision steps, the worst clearance, the mean ``tracking_error`` and its ratio to the
baseline's (same plant, filter setting, scenarios and seeds), solver failures, GPI's
recoveries, the filter's interventions and the median controller time per step.

The default set is the committed regression set (:data:`REGRESSION_SET`, 30 scenarios
of ``tracking scenarios generate --seed 11``). The command line lives in
:mod:`tracking.experiments.bench` (``tracking bench safety``).
"""

from __future__ import annotations

import itertools
import json
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tracking.controllers.safety import FILTERS as SAFETY_FILTERS
from tracking.controllers.safety import SafetyOptions
from tracking.core.errors import UserError
from tracking.experiments.arguments import check_option_sets, parse_sets
from tracking.experiments.executor import Executor
from tracking.experiments.sweep import execute
from tracking.experiments.sweep.spec import Task
from tracking.problem.generate import HELD_OUT_SET, REGRESSION_SET
from tracking.problem.scenario import load_scenario

# The committed sets, by the name ``--set-name`` takes.
SETS = {"regression": REGRESSION_SET, "held-out": HELD_OUT_SET}


def scenario_files(folder: str | Path) -> list[str]:
    """The scenario files (``*.toml``) of ``folder``, sorted."""
    d = Path(folder)
    if not d.is_dir():
        raise UserError(f"--scenarios {d}: not a folder")
    files = sorted(str(p) for p in d.glob("*.toml"))
    if not files:
        raise UserError(f"--scenarios {d}: holds no scenario file (*.toml)")
    return files


@dataclass(frozen=True)
class SafetyBench:
    """What to run: every scenario × controller × plant × filter setting × seed."""

    scenarios: tuple[str, ...]
    controllers: tuple[str, ...] = ("baseline", "cec", "gpi")
    sims: tuple[str, ...] = ("kinematic",)
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    filters: tuple[str, ...] = ("off", SafetyOptions().method)  # FILTERS: off or a method
    noise: bool = True
    fixed: tuple[tuple[str, Any], ...] = ()  # --set items for every run

    def tasks(self) -> list[Task]:
        out = []
        for sc, ctrl, sim, filt, seed in itertools.product(
                self.scenarios, self.controllers, self.sims, self.filters, self.seeds):
            out.append(Task(sc, ctrl, sim, seed, self.noise, filter_settings(filt),
                            self.fixed))
        return out

    def validate(self) -> None:
        """Load every scenario with the fixed overrides and check the options before any
        run, so a typo is one error now, not a column of failed rows."""
        scenario_sets, option_sets = split_sets(self.fixed)
        for path in self.scenarios:
            load_scenario(path, scenario_sets)
        check_option_sets(option_sets)


# A filter setting: off, or the filter by its ``safety.method``.
FILTERS = ("off", *SAFETY_FILTERS)


def filter_settings(label: str) -> tuple[tuple[str, Any], ...]:
    """The ``--set`` items of one filter setting (they win over the bench's fixed ones)."""
    if label not in FILTERS:
        raise ValueError(f"a filter setting is one of {', '.join(FILTERS)}, got {label!r}")
    if label == "off":
        return (("safety.filter", False),)
    return (("safety.filter", True), ("safety.method", label))


def parse_filters(text: str, fixed: Sequence[tuple[str, Any]] = ()) -> tuple[str, ...]:
    """``--filter``: ``off``, ``on`` (the filter of ``safety.method``, the default method
    unless a fixed ``--set`` names another), ``both`` (off and on) or a comma list of
    FILTERS."""
    method = str(dict(fixed).get("safety.method", SafetyOptions().method))
    named = {"on": (method,), "both": ("off", method)}
    if text in named:
        return named[text]
    out = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [t for t in out if t not in FILTERS]
    if bad or not out or len(set(out)) != len(out):
        raise UserError(f"--filter {text}: want off, on, both or a list of "
                        f"{', '.join(FILTERS)} without repeats")
    return out


def split_sets(fixed: Sequence[tuple[str, Any]]) -> tuple[dict[str, Any], dict[str, dict]]:
    """Fixed ``--set`` pairs split into scenario overrides and options by namespace."""
    return parse_sets([f"{k}={json.dumps(v)}" for k, v in fixed])


def run_tasks(tasks: Sequence[Task], *, backend: str = "local", workers: int = 1,
              address: str | None = None,
              on_row: Callable[[dict[str, Any]], None] | None = None,
              max_retries: int = 2) -> list[dict[str, Any]]:
    """Run ``tasks`` on the :class:`~tracking.experiments.executor.Executor`; the rows, in
    task order. GPI's policies are solved first, one task per policy (the scenario as
    each plant realises it), so parallel workers never solve one side by side."""
    rows: dict[str, dict[str, Any]] = {}

    def keep(row: dict[str, Any]) -> None:
        if row["task_id"] not in rows:
            rows[row["task_id"]] = row
            if on_row is not None:
                on_row(row)

    with Executor(backend, workers, address, max_retries) as executor:
        execute.run_tasks(executor, tasks, keep)
    return [rows[t.task_id] for t in tasks]


def _filter_of(row: dict[str, Any]) -> str:
    """A row's filter setting: off, or its safety.method."""
    if not row.get("safety.filter", False):
        return "off"
    return str(row.get("safety.method", SafetyOptions().method))


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One record per (plant, filter, controller): the benchmark's figures."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["sim"], _filter_of(r), r["controller"]), []).append(r)
    out = []
    for (sim, filt, ctrl), members in groups.items():
        ok = [r for r in members if r.get("status") == "ok"]
        rec: dict[str, Any] = {"sim": sim, "filter": filt, "controller": ctrl,
                               "runs": len(members), "failed_runs": len(members) - len(ok)}
        if ok:
            rec.update(
                runs_with_collision=sum(r["collisions"] > 0 for r in ok),
                collision_steps=sum(int(r["collisions"]) for r in ok),
                worst_clearance=min(float(r["min_clearance"]) for r in ok),
                mean_tracking_error=statistics.fmean(float(r["tracking_error"]) for r in ok),
                solver_failures=sum(int(r["solver_failures"]) for r in ok),
                recoveries=sum(int(r.get("counters.recoveries", 0)) for r in ok),
                interventions=sum(int(r.get("counters.interventions", 0)) for r in ok),
                step_ms_median=statistics.median(float(r["step_time_ms.median"]) for r in ok),
                collided=sorted({f"{Path(r['scenario']).stem}#{r['seed']}" for r in ok
                                 if r["collisions"] > 0}),
            )
        if ok and all("filter_ms.median" in r for r in ok):  # the filter's own time
            rec["filter_ms_median"] = statistics.median(float(r["filter_ms.median"])
                                                        for r in ok)
        out.append(rec)
    # the ratio to the baseline over the same scenarios and seeds
    te = {(r["sim"], _filter_of(r), r["controller"], r["scenario"], r["seed"]):
          float(r["tracking_error"]) for r in rows if r.get("status") == "ok"}
    for rec in out:
        mine = [(v, te.get((sim, filt, "baseline", sc, seed)))
                for (sim, filt, ctrl, sc, seed), v in te.items()
                if (sim, filt, ctrl) == (rec["sim"], rec["filter"], rec["controller"])]
        pairs = [(a, b) for a, b in mine if b is not None]
        base = sum(b for _, b in pairs)
        rec["ratio_to_baseline"] = sum(a for a, _ in pairs) / base if base > 0 else None
    # the filter's cost: median step time with it on against off, same runs otherwise
    for rec in out:
        if rec["filter"] != "off":
            off = next((o for o in out if (o["sim"], o["controller"], o["filter"]) ==
                        (rec["sim"], rec["controller"], "off")), None)
            if off is not None and "step_ms_median" in off and "step_ms_median" in rec:
                rec["filter_overhead_ms"] = rec["step_ms_median"] - off["step_ms_median"]
                if off.get("mean_tracking_error"):
                    rec["tracking_error_vs_off"] = (rec["mean_tracking_error"]
                                                    / off["mean_tracking_error"])
    out.sort(key=lambda r: (r["sim"], FILTERS.index(r["filter"]), r["controller"]))
    return out


def _f(v: Any, digits: int) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def markdown_table(summary: Sequence[dict[str, Any]]) -> str:
    """The figures as a Markdown table, one row per plant × filter × controller."""
    head = ["plant", "controller", "filter", "runs", "runs with a collision",
            "collision steps", "worst clearance [m]", "mean tracking_error", "× baseline",
            "solver failures", "GPI recoveries", "filter interventions", "median ms/step",
            "the filter's own ms/step"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in summary:
        if "mean_tracking_error" not in r:
            lines.append(f"| {r['sim']} | {r['controller']} | {r['filter']}"
                         f" | {r['runs']} (all failed) |" + " – |" * (len(head) - 4))
            continue
        failed = f" ({r['failed_runs']} failed)" if r["failed_runs"] else ""
        cells = [r["sim"], r["controller"], r["filter"], f"{r['runs']}{failed}",
                 str(r["runs_with_collision"]),
                 str(r["collision_steps"]), _f(r["worst_clearance"], 3),
                 _f(r["mean_tracking_error"], 1), _f(r["ratio_to_baseline"], 2),
                 str(r["solver_failures"]), str(r["recoveries"]), str(r["interventions"]),
                 _f(r["step_ms_median"], 3), _f(r.get("filter_ms_median"), 3)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def per_scenario(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per plant, filter setting and scenario: each controller's mean tracking_error, its
    seed spread (the largest over the smallest, over the seeds; None with one seed or a
    zero) and runs with a collision, and CEC's mean over GPI's (``cec_over_gpi``) where
    both ran; empty when only one controller ran."""
    groups: dict[tuple, dict[str, list[dict[str, Any]]]] = {}
    for r in rows:
        if r.get("status") == "ok":
            key = (r["sim"], _filter_of(r), Path(r["scenario"]).stem)
            groups.setdefault(key, {}).setdefault(r["controller"], []).append(r)
    if len({c for g in groups.values() for c in g}) < 2:
        return []
    out = []
    for (sim, filt, scenario), by_ctrl in sorted(groups.items()):
        means = {c: statistics.fmean(float(r["tracking_error"]) for r in rs)
                 for c, rs in sorted(by_ctrl.items())}
        hits = {c: sum(r["collisions"] > 0 for r in rs) for c, rs in sorted(by_ctrl.items())}
        spread = {c: _spread([float(r["tracking_error"]) for r in rs])
                  for c, rs in sorted(by_ctrl.items())}
        ratio = (means["cec"] / means["gpi"] if "cec" in means and means.get("gpi")
                 else None)
        out.append({"sim": sim, "filter": filt, "scenario": scenario,
                    "mean_tracking_error": means, "seed_spread": spread,
                    "runs_with_collision": hits, "cec_over_gpi": ratio})
    return out


def _spread(values: list[float]) -> float | None:
    """max / min of ``values`` (None for fewer than two, or a minimum of 0)."""
    if len(values) < 2 or min(values) <= 0:
        return None
    return max(values) / min(values)


def per_scenario_table(pairs: Sequence[dict[str, Any]]) -> str:
    """:func:`per_scenario` as a Markdown table, with CEC/GPI's median ratio and count of
    scenarios CEC tracks better on, per plant and filter setting."""
    ctrls = sorted({c for p in pairs for c in p["mean_tracking_error"]})
    head = ["plant", "filter", "scenario", *(f"{c} tracking_error" for c in ctrls)]
    ratio = any(p["cec_over_gpi"] is not None for p in pairs)
    head += ["CEC / GPI"] if ratio else []
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in pairs:
        cells = [p["sim"], p["filter"], p["scenario"]]
        for c in ctrls:
            v, hit = p["mean_tracking_error"].get(c), p["runs_with_collision"].get(c, 0)
            cells.append("–" if v is None else f"{v:.1f}" + (f" ({hit} hit)" if hit else ""))
        if ratio:
            cells.append(_f(p["cec_over_gpi"], 2))
        lines.append("| " + " | ".join(cells) + " |")
    if ratio:
        for sim, filt in sorted({(p["sim"], p["filter"]) for p in pairs}):
            rs = [p["cec_over_gpi"] for p in pairs if (p["sim"], p["filter"]) == (sim, filt)
                  and p["cec_over_gpi"] is not None]
            if rs:
                lines.append(f"\n{sim}, filter {filt}: CEC / GPI median "
                             f"{statistics.median(rs):.2f}, mean {statistics.fmean(rs):.2f}, "
                             f"max {max(rs):.2f}; CEC better on {sum(r < 1 for r in rs)} "
                             f"of {len(rs)} scenarios{_worst_spread(pairs, sim, filt)}")
    return "\n".join(lines)


def _worst_spread(pairs: Sequence[dict[str, Any]], sim: str, filt: str) -> str:
    """"; seed spread (max/min) CEC worst X (scenario), GPI worst Y (scenario)" for one
    plant and filter setting, or "" with one seed."""
    parts = []
    for c in ("cec", "gpi"):
        got = [(p["seed_spread"][c], p["scenario"]) for p in pairs
               if (p["sim"], p["filter"]) == (sim, filt)
               and p["seed_spread"].get(c) is not None]
        if got:
            worst, where = max(got)
            parts.append(f"{c.upper()} worst {worst:.2f} ({where})")
    return "; seed spread (max/min) " + ", ".join(parts) if parts else ""


def result_json(bench: SafetyBench, summary: list[dict[str, Any]],
                rows: list[dict[str, Any]]) -> dict[str, Any]:
    return {"scenarios": [Path(s).name for s in bench.scenarios],
            "controllers": list(bench.controllers), "sims": list(bench.sims),
            "seeds": list(bench.seeds), "filters": list(bench.filters), "noise": bench.noise,
            "fixed": [list(kv) for kv in bench.fixed], "summary": summary,
            "failed": [{"scenario": Path(r["scenario"]).name, "controller": r["controller"],
                        "sim": r["sim"], "seed": r["seed"], "error": r.get("error", "")}
                       for r in rows if r.get("status") != "ok"]}


__all__ = ["FILTERS", "REGRESSION_SET", "SETS", "SafetyBench", "filter_settings",
           "markdown_table", "parse_filters", "per_scenario",
           "per_scenario_table", "result_json", "run_tasks", "scenario_files", "split_sets",
           "summarize"]
