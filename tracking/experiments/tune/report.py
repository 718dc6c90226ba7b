"""What a study found: the best trials, the parameters' importances (Optuna's fANOVA) and
figures (Optuna's matplotlib visualisations) written to ``OUT/report/``."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

from tracking.core.errors import UserError
from tracking.core.files import atomic_output
from tracking.experiments.tune.study import DEFAULT_STUDY, SPEC_ATTR, STORAGE_FILE, require_optuna

REPORT_DIR = "report"
# Figure name -> the optuna.visualization.matplotlib function that draws it.
FIGURES = {
    "history.png": "plot_optimization_history",
    "importances.png": "plot_param_importances",
    "slice.png": "plot_slice",
    "intermediate.png": "plot_intermediate_values",
}


def load_study(out_dir: str | Path, storage: str | None = None,
               study_name: str = DEFAULT_STUDY):
    """The study of ``out_dir`` (or of ``storage``), read only."""
    optuna = require_optuna()
    out = Path(out_dir)
    if storage is None and not (out / STORAGE_FILE).is_file():
        raise UserError(f"--report {out}: holds no study ({STORAGE_FILE} not found)")
    from tracking.experiments.tune.study import storage_url

    store = optuna.storages.RDBStorage(storage_url(out, storage))
    if study_name not in optuna.study.get_all_study_names(store):
        raise UserError(f"--report {storage or out}: holds no study {study_name!r}")
    return optuna.load_study(study_name=study_name, storage=store)


def best_trials(study, top: int = 10) -> list[Any]:
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return sorted(done, key=lambda t: t.value)[:top]


def importances(study) -> dict[str, float] | None:
    """fANOVA importances of the searched keys, or None with fewer than two complete
    trials or nothing that varied."""
    import optuna

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return optuna.importance.get_param_importances(study)
    except (RuntimeError, ValueError):
        return None


def summary(study, top: int = 10) -> str:
    """The study in text: counts, the best trials as a table, importances."""
    from optuna.trial import TrialState

    spec = study.user_attrs.get(SPEC_ATTR, {})
    trials = study.get_trials(deepcopy=False)
    counts = {s.name.lower(): sum(t.state == s for t in trials) for s in TrialState}
    lines = [f"study {study.study_name}: {spec.get('controller')} on {spec.get('sim')}, "
             f"scenarios {', '.join(spec.get('scenarios', []))}, "
             f"{len(spec.get('seeds', []))} seeds, noise {'on' if spec.get('noise') else 'off'}",
             "trials: " + ", ".join(f"{n} {k}" for k, n in counts.items() if n)]
    best = best_trials(study, top)
    if not best:
        lines.append("no complete trial yet")
        return "\n".join(lines)
    keys = [p["key"] for p in spec.get("space", [])] or sorted(best[0].params)
    lines.append("")
    lines.append("| trial | objective | tracking_error (mean) | collisions | failed runs | "
                 + " | ".join(keys) + " |")
    lines.append("|" + "---|" * (5 + len(keys)))
    for t in best:
        a = t.user_attrs
        te = a.get("mean_tracking_error")
        cells = [str(t.number), f"{t.value:.4g}", "-" if te is None else f"{te:.4g}",
                 str(a.get("collisions", "-")), str(a.get("failed_runs", "-"))]
        cells += [_fmt(t.params.get(k)) for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    imp = importances(study)
    lines.append("")
    if imp:
        lines.append("importance (fANOVA): " + ", ".join(f"{k} {v:.2f}" for k, v in imp.items()))
    else:
        lines.append("importance: needs two or more complete trials that differ")
    b = best[0]
    sets = " ".join(f"--set {k}={json.dumps(v)}" for k, v in b.params.items())
    lines.append(f"best: trial {b.number}, objective {b.value:.4g}: {sets}")
    return "\n".join(lines)


def write_figures(study, out_dir: str | Path, force: bool = False) -> list[Path]:
    """Draw :data:`FIGURES` into ``out_dir/report``; figures that need more trials than
    the study has are left out. Refuses to overwrite without ``force``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna.visualization.matplotlib as vis

    folder = Path(out_dir) / REPORT_DIR
    if not force:
        for name in FIGURES:
            if (folder / name).exists():
                raise UserError(f"{folder / name}: exists (pass --force to overwrite)")
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fn in FIGURES.items():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ax = getattr(vis, fn)(study)
        except (RuntimeError, ValueError):
            continue
        fig = _figure(ax)
        if fig is None or not fig.axes or not any(a.has_data() for a in fig.axes):
            if fig is not None:
                plt.close(fig)
            continue
        fig.set_size_inches(8, 5)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # colour bars do not take part; harmless
            fig.tight_layout()
        with atomic_output(folder / name, "wb") as fh:
            fig.savefig(fh, format="png", dpi=100)
        plt.close(fig)
        written.append(folder / name)
    return written


def _figure(ax):
    import numpy as np

    first = np.ravel(ax)[0] if isinstance(ax, np.ndarray) else ax
    return getattr(first, "figure", None)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)
