"""``tracking report``: a sweep's results as a Markdown table and figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from tracking.core.errors import UserError
from tracking.experiments.sweep.execute import METRIC_COLUMNS
from tracking.experiments.sweep.store import aggregate, read_rows

TABLE_METRICS = [
    ("tracking_error", "tracking_error", 2),
    ("seed_error", "seed_error", 2),
    ("position_rmse", "pos. RMSE [m]", 3),
    ("min_clearance", "min clear. [m]", 3),
    ("collisions", "collisions", 1),
    ("step_time_ms.median", "median ms/step", 3),
    ("solver_failures", "failures", 1),
]


# Metrics where a larger value is better; for every other one smaller is better.
HIGHER_IS_BETTER = {"min_clearance"}


def _value(stat: dict[str, Any], key: str, missing: float) -> float:
    """A statistic, ``missing`` when it is undefined (None), zero kept as zero."""
    v = stat[key]
    return missing if v is None else float(v)


def best_record(recs: list[dict[str, Any]], metric: str) -> dict[str, Any]:
    """The configuration with the best mean of ``metric`` (larger is better only for
    HIGHER_IS_BETTER); configurations with no finished run come last."""
    sign = -1.0 if metric in HIGHER_IS_BETTER else 1.0
    return min(recs, key=lambda r: (r["metrics"][metric]["mean"] is None,
                                    sign * _value(r["metrics"][metric], "mean", 0.0)))


def load_sweep(sweep_dir: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    d = Path(sweep_dir)
    try:
        spec = json.loads((d / "sweep.json").read_text())
    except FileNotFoundError:
        raise UserError(f"{d}: not a sweep directory (no sweep.json)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise UserError(f"{d}/sweep.json: unreadable: {exc}") from None
    ok = (isinstance(spec, dict) and isinstance(spec.get("grid"), list)
          and all(isinstance(g, list) and len(g) == 2 and isinstance(g[0], str)
                  for g in spec["grid"])
          and all(isinstance(spec.get(k), list) and spec.get(k)
                  for k in ("controllers", "sims", "seeds"))
          and isinstance(spec.get("scenario"), str) and isinstance(spec.get("noise"), bool))
    if not ok:
        raise UserError(f"{d}/sweep.json: not a sweep definition written by `tracking sweep`")
    rows = read_rows(d / "runs.jsonl")
    if not rows:
        raise UserError(f"{d}: the sweep has no finished runs yet")
    return spec, rows


def fmt(stat: dict[str, Any], digits: int) -> str:
    if stat["mean"] is None:
        return "–"
    text = f"{stat['mean']:.{digits}f}"
    if stat["ci95"] is not None:
        text += f" ± {stat['ci95']:.{digits}f}"
    return text


def markdown_table(agg: list[dict[str, Any]], keys: list[str],
                   metrics=TABLE_METRICS) -> str:
    """One row per configuration: mean ± 95 % CI half-width over its seeds."""
    head = [*keys, "controller", "sim", "noise", "n", *[label for _, label, _ in metrics]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rec in agg:
        cells = [json.dumps(rec[k]) if isinstance(rec[k], list) else str(rec[k]) for k in keys]
        cells += [rec["controller"], rec["sim"], "on" if rec["noise"] else "off",
                  f"{rec['n']}" + (f" ({rec['failed']} failed)" if rec["failed"] else "")]
        cells += [fmt(rec["metrics"][m], d) for m, _, d in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def legend_label(series: str, keys: list[str], values: list[Any]) -> str:
    """A figure's legend entry: the series and the other swept keys' values,
    ``cec / kinematic (cost.R = 1, cost.q = 10)``."""
    if not keys:
        return series
    pairs = (f"{k} = {json.dumps(v)}" for k, v in zip(keys, values, strict=True))
    return f"{series} ({', '.join(pairs)})"


def _pyplot():
    """pyplot on the Agg backend (files only), chosen when a report is drawn, not when
    this module is imported."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _series(rec: dict[str, Any]) -> str:
    return f"{rec['controller']} / {rec['sim']}"


def write_report(sweep_dir: str | Path, metric: str = "tracking_error",
                 force: bool = False) -> Path:
    """Write ``SWEEP_DIR/report/report.md`` and its figures; return the Markdown path."""
    if metric not in METRIC_COLUMNS:
        raise UserError(f"--metric {metric}: unknown (choose from {', '.join(METRIC_COLUMNS)})")
    spec, rows = load_sweep(sweep_dir)
    keys = [k for k, _ in spec["grid"]]
    out = Path(sweep_dir) / "report"
    md_path = out / "report.md"
    if md_path.exists() and not force:
        raise UserError(f"{md_path}: exists (pass --force to overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    agg = aggregate(rows, keys)
    figures = [key_figure(agg, keys, key, metric, out) for key in keys]
    if len({_series(r) for r in agg}) > 1 or not keys:
        figures.append(series_figure(agg, metric, out))
    failed = sum(r.get("status") != "ok" for r in rows)
    seeds = spec["seeds"]
    lines = [
        f"# Sweep report: {spec['scenario']}",
        "",
        f"{len(rows)} runs ({failed} failed); controllers {', '.join(spec['controllers'])}; "
        f"simulators {', '.join(spec['sims'])}; noise {'on' if spec['noise'] else 'off'}; "
        f"{len(seeds)} seeds ({seeds[0]}–{seeds[-1]}). Cells are mean ± 95 % confidence "
        "half-width (Student t) over seeds.",
        "",
        markdown_table(agg, keys),
        "",
    ]
    for title, name in figures:
        lines += [f"![{title}]({name})", ""]
    md_path.write_text("\n".join(lines), encoding="utf-8")
    return md_path


def key_figure(agg: list[dict[str, Any]], keys: list[str], key: str, metric: str,
               out: Path) -> tuple[str, str]:
    """``metric`` against swept ``key``: a line per series and setting of the other keys,
    its 95 % CI shaded; written to ``out``. Returns (title, file name)."""
    values = [v for v in dict.fromkeys(json.dumps(r[key]) for r in agg)]
    numeric = all(isinstance(json.loads(v), int | float) for v in values)
    others = [k for k in keys if k != key]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    for series in dict.fromkeys(_series(r) for r in agg):
        groups: dict[str, list[dict[str, Any]]] = {}
        for rec in agg:
            if _series(rec) == series:
                groups.setdefault(json.dumps([rec[k] for k in others]), []).append(rec)
        for other, recs in groups.items():
            xs = [json.loads(json.dumps(r[key])) for r in recs]
            x = np.array(xs, float) if numeric else np.arange(len(xs))
            mean = np.array([_value(r["metrics"][metric], "mean", np.nan) for r in recs])
            ci = np.array([_value(r["metrics"][metric], "ci95", 0.0) for r in recs])
            order = np.argsort(x)
            label = legend_label(series, others, json.loads(other))
            line, = ax.plot(x[order], mean[order], "o-", label=label)
            ax.fill_between(x[order], (mean - ci)[order], (mean + ci)[order],
                            color=line.get_color(), alpha=0.2)
            if not numeric:
                ax.set_xticks(x, [str(v) for v in xs])
    ax.set_xlabel(key)
    ax.set_ylabel(f"{metric} (mean, 95% CI)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    name = f"{metric}_vs_{key}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return f"{metric} against {key}", name


def series_figure(agg: list[dict[str, Any]], metric: str, out: Path) -> tuple[str, str]:
    """A bar per series (controller / simulator) at its best setting of ``metric``;
    written to ``out``. Returns (title, file name)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    labels, means, cis = [], [], []
    for series in dict.fromkeys(_series(r) for r in agg):
        recs = [r for r in agg if _series(r) == series]
        best = best_record(recs, metric)
        labels.append(series + ("" if len(recs) == 1 else "\n(best setting)"))
        means.append(_value(best["metrics"][metric], "mean", np.nan))
        cis.append(_value(best["metrics"][metric], "ci95", 0.0))
    ax.bar(range(len(labels)), means, yerr=cis, capsize=6,
           color=plt.cm.tab10(np.arange(len(labels)) % 10))
    ax.set_xticks(range(len(labels)), labels, fontsize=8)
    ax.set_ylabel(f"{metric} (mean, 95% CI)")
    ax.grid(alpha=0.3, axis="y")
    name = f"{metric}_by_controller.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return f"{metric} by controller and simulator", name
