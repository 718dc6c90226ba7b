"""A tuning study: Optuna (TPE sampler, Wilcoxon pruner) over ``--set`` keys, every trial
a small sweep (seeds × scenarios) run by the sweep engine.

The objective is the mean ``tracking_error`` over the trial's runs plus
``collision_penalty`` per collision step (summed over the runs). The penalty is twice an
upper bound on the ``tracking_error`` of any collision-free run of the trial's scenarios
(a robot that never touches a wall stays inside the arena, so each step's error is at
most the farthest arena corner from the reference plus π), so a setting with one
collision step scores worse than every collision-free one. A failed run counts as a run
at the penalty with one collision step.

Pruning: each (seed, scenario) run is an instance with a fixed id, reported to the
pruner as its own step (``tracking_error`` plus the penalty for its collisions). Seeds
run in chunks that keep the workers busy; after each chunk Optuna's ``WilcoxonPruner``
stops the trial when a signed-rank test on the instances run so far says, at
``prune_p``, that it is worse than the best trial: bad trials end on their first seeds.

The study lives in Optuna's storage (``OUT/study.db``, SQLite, unless a storage URL is
given): finished trials are never run again. A trial left running by a killed process
is marked failed on ``--resume`` and its parameters are tried again. ``OUT/runs.jsonl``
keeps every run's row, tagged with its trial number.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import socket
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from tracking.core.errors import UserError
from tracking.experiments.executor import Executor
from tracking.experiments.sweep.execute import run_tasks
from tracking.experiments.sweep.spec import Task
from tracking.experiments.tune.space import Param

DEFAULT_STUDY = "tune"
STORAGE_FILE = "study.db"
RUNS_FILE = "runs.jsonl"
LOCK_FILE = "tune.lock"
SPEC_ATTR = "tracking_tune_spec"
PRUNE_P = 0.1  # the Wilcoxon pruner's p-value threshold


@dataclass(frozen=True)
class TuneSpec:
    """What a study searches and how each trial is measured."""

    controller: str
    space: tuple[Param, ...]
    scenarios: tuple[str, ...] = ("lissajous",)
    sim: str = "kinematic"
    seeds: tuple[int, ...] = (0,)
    noise: bool = True
    fixed: tuple[tuple[str, Any], ...] = ()
    sampler_seed: int = 0

    def tasks(self, values: dict[str, Any], seeds: Sequence[int]) -> list[Task]:
        """The runs of one trial with ``values`` for the searched keys."""
        settings = tuple((p.key, values[p.key]) for p in self.space if p.key in values)
        return [Task(sc, self.controller, self.sim, seed, self.noise, settings, self.fixed)
                for seed in seeds for sc in self.scenarios]

    def to_json(self) -> dict[str, Any]:
        return {"controller": self.controller, "sim": self.sim,
                "space": [p.to_json() for p in self.space],
                "scenarios": list(self.scenarios), "seeds": list(self.seeds),
                "noise": self.noise, "fixed": [list(kv) for kv in self.fixed],
                "sampler_seed": self.sampler_seed}


def validate(spec: TuneSpec) -> None:
    """Check every scenario, the fixed ``--set`` values and both ends of every searched
    range (every choice of a categorical) before the first trial runs."""
    from tracking.experiments.sweep import SweepSpec
    from tracking.experiments.sweep import validate as validate_sweep

    fixed_keys = {k for k, _ in spec.fixed}
    for p in spec.space:
        if p.key in fixed_keys:
            raise UserError(f"--space {p.key}: also given with --set (give it once)")
    base = [{p.key: p.ends()[0] for p in spec.space}]
    configs = [{p.key: p.ends()[-1] for p in spec.space}]
    for p in spec.space:
        configs += [{**base[0], p.key: v} for v in p.ends()[1:-1]]
    for scenario in spec.scenarios:
        validate_sweep(SweepSpec(scenario=scenario, controllers=(spec.controller,),
                                 sims=(spec.sim,), seeds=spec.seeds[:1], noise=spec.noise,
                                 fixed=spec.fixed))
        for values in base + configs:
            grid = tuple((k, (v,)) for k, v in values.items())
            try:
                validate_sweep(SweepSpec(scenario=scenario, grid=grid,
                                         controllers=(spec.controller,), sims=(spec.sim,),
                                         seeds=spec.seeds[:1], noise=spec.noise,
                                         fixed=spec.fixed))
            except UserError as exc:
                where = ", ".join(f"{k}={v}" for k, v in values.items())
                raise UserError(f"--space at {where}: {exc}") from None


def error_bound(scenario) -> float:
    """The largest ``tracking_error`` a collision-free run of ``scenario`` can have:
    Σ_k (distance from r_k to the farthest arena corner + π)."""
    refs = scenario.reference.sample(np.arange(1, scenario.steps + 1))
    xmin, xmax, ymin, ymax = scenario.arena.bounds
    corners = np.array([[xmin, ymin], [xmin, ymax], [xmax, ymin], [xmax, ymax]])
    far = np.linalg.norm(refs[:, None, :2] - corners[None], axis=-1).max(axis=1)
    return float(np.sum(far + math.pi))


def collision_penalty(spec: TuneSpec, values: dict[str, Any]) -> float:
    """The penalty per collision step of a trial: twice the largest :func:`error_bound`
    over its scenarios (loaded with the trial's values), so it exceeds the error of every
    collision-free setting."""
    from tracking.experiments.arguments import parse_sets
    from tracking.problem.scenario import load_scenario

    bounds = []
    for task in spec.tasks(values, spec.seeds[:1]):
        scenario_sets, _ = parse_sets(task.set_items())
        bounds.append(error_bound(load_scenario(task.scenario, scenario_sets)))
    return 2.0 * max(bounds)


def run_value(row: dict[str, Any], penalty: float) -> float:
    """One run's figure for the pruner: its ``tracking_error`` plus the penalty for its
    collision steps (a failed run: the penalty, plus one collision step)."""
    if row.get("status") != "ok":
        return 2.0 * penalty
    return float(row["tracking_error"]) + penalty * int(row["collisions"])


def score(rows: Sequence[dict[str, Any]], penalty: float) -> dict[str, Any]:
    """The objective of a trial's rows so far, and the figures it is made of."""
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = len(rows) - len(ok)
    collisions = int(sum(int(r["collisions"]) for r in ok))
    mean_te = (sum(float(r["tracking_error"]) for r in ok) + failed * penalty) / len(rows)
    return {"value": mean_te + penalty * (collisions + failed), "runs": len(rows),
            "failed_runs": failed, "collisions": collisions,
            "mean_tracking_error": (sum(float(r["tracking_error"]) for r in ok) / len(ok)
                                    if ok else None)}


def seed_chunks(seeds: Sequence[int], n_scenarios: int, workers: int) -> list[list[int]]:
    """Seeds in chunks of enough runs to keep ``workers`` busy; the pruner looks after
    each chunk."""
    per = max(1, math.ceil(workers / max(1, n_scenarios)))
    return [list(seeds[i:i + per]) for i in range(0, len(seeds), per)]


def require_optuna():
    try:
        import optuna
    except ImportError:
        raise UserError("tune: Optuna is not installed (pip install 'tracking[tune]')") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def storage_url(out_dir: str | Path, storage: str | None) -> str:
    return storage or f"sqlite:///{(Path(out_dir) / STORAGE_FILE).resolve()}"


@contextmanager
def locked(out_dir: Path) -> Iterator[None]:
    """Hold ``OUT/tune.lock``: one ``tracking tune`` at a time per directory."""
    with open(out_dir / LOCK_FILE, "a+") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise UserError(f"--out {out_dir}: another tracking tune is running on it") from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _prepare_out(out_dir: Path) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"--out {out_dir}: is not a directory")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out_dir}: cannot create it: {exc.strerror or exc}") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise UserError(f"--out {out_dir}: is not writable")


def _append_rows(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    with open(path, "a", encoding="utf-8") as fh:
        for row in rows:
            fh.write(json.dumps(row) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _recover(optuna, study, storage, owner: str) -> int:
    """Mark this directory's trials left running by a killed process as failed and queue
    their parameters again (once). Returns how many were queued."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    for t in trials:
        if t.state == TrialState.RUNNING and t.user_attrs.get("owner") == owner:
            storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
    retried = {t.user_attrs.get("retry_of") for t in study.get_trials(deepcopy=False)}
    queued = 0
    for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
        if t.user_attrs.get("owner") == owner and t.number not in retried:
            study.enqueue_trial(t.params, user_attrs={"retry_of": t.number})
            queued += 1
    return queued


def open_study(out_dir: str | Path, storage: str | None, study_name: str,
               spec: TuneSpec, resume: bool, prune_p: float = PRUNE_P):
    """Create the study, or load it on ``resume`` after checking it is the same study."""
    optuna = require_optuna()
    url = storage_url(out_dir, storage)
    store = optuna.storages.RDBStorage(url)
    exists = study_name in optuna.study.get_all_study_names(store)
    where = storage or str(out_dir)
    if exists and not resume:
        raise UserError(f"--out {where}: holds the study {study_name!r} already "
                        "(pass --resume to continue it, or choose another --out or --study)")
    if resume and not exists:
        raise UserError(f"--resume: {where} holds no study {study_name!r} to resume")
    study = optuna.create_study(
        storage=store, study_name=study_name, direction="minimize", load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=spec.sampler_seed),
        pruner=_pruner(optuna, prune_p))
    new = json.loads(json.dumps(spec.to_json()))
    old = study.user_attrs.get(SPEC_ATTR)
    if old is None:
        study.set_user_attr(SPEC_ATTR, new)
    elif old != new:
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        raise UserError(f"--resume: {where} holds a different study {study_name!r} "
                        f"(differs in: {', '.join(diff)})")
    return optuna, study, store


def _pruner(optuna, prune_p: float):
    if prune_p <= 0:
        return optuna.pruners.NopPruner()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # experimental in Optuna 3.6-4
        return optuna.pruners.WilcoxonPruner(p_threshold=prune_p, n_startup_steps=2)


def finished_trials(study) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False,
                                states=(TrialState.COMPLETE, TrialState.PRUNED)))


def trial_rows(executor: Executor, tasks: Sequence[Task]) -> list[dict[str, Any]]:
    """The rows of ``tasks`` run on ``executor``, in the order of ``tasks``."""
    rows: dict[str, dict[str, Any]] = {}
    run_tasks(executor, tasks, lambda row: rows.setdefault(row["task_id"], row))
    return [rows[t.task_id] for t in tasks]


class Objective:
    """A trial: its seeds chunk by chunk on the executor, each run reported to the pruner,
    every row appended to ``runs_path``; pruned when the pruner says so."""

    def __init__(self, optuna, spec: TuneSpec, executor: Executor, runs_path: Path,
                 owner: str):
        self.optuna, self.spec, self.executor = optuna, spec, executor
        self.runs_path, self.owner = runs_path, owner
        self.chunks = seed_chunks(spec.seeds, len(spec.scenarios), executor.workers)
        self.instance = {(seed, sc): i for i, (seed, sc) in enumerate(
            (seed, sc) for seed in spec.seeds for sc in spec.scenarios)}

    def __call__(self, trial) -> float:
        trial.set_user_attr("owner", self.owner)
        values = {p.key: p.suggest(trial) for p in self.spec.space}
        penalty = collision_penalty(self.spec, values)
        trial.set_user_attr("collision_penalty", penalty)
        rows, finished = self._run(trial, values, penalty)
        s = score(rows, penalty)
        for key in ("runs", "failed_runs", "collisions", "mean_tracking_error"):
            trial.set_user_attr(key, s[key])
        errors = sorted({r["error"] for r in rows if r.get("status") != "ok"})
        if errors:
            trial.set_user_attr("errors", errors[:3])
        if not finished:
            raise self.optuna.TrialPruned()
        return s["value"]

    def _run(self, trial, values: dict[str, Any],
             penalty: float) -> tuple[list[dict[str, Any]], bool]:
        """The trial's rows chunk by chunk, and whether every chunk ran (not pruned)."""
        rows: list[dict[str, Any]] = []
        for i, chunk in enumerate(self.chunks):
            new = trial_rows(self.executor, self.spec.tasks(values, chunk))
            for r in new:
                r["trial"] = trial.number
            _append_rows(self.runs_path, new)
            rows += new
            for r in new:
                trial.report(run_value(r, penalty),
                             step=self.instance[r["seed"], r["scenario"]])
            if i == len(self.chunks) - 1:
                return rows, True
            if trial.should_prune():
                return rows, False
        return rows, True


class _Bar:
    """The study's progress bar: finished trials, the best objective, pruned trials."""

    def __init__(self, optuna, trials: int, done: int):
        self.optuna = optuna
        self.bar = tqdm(total=trials, initial=done, unit="trial", desc="tune", disable=None)

    def __call__(self, study, trial) -> None:
        best = _best_value(study)
        pruned = len(study.get_trials(deepcopy=False,
                                      states=(self.optuna.trial.TrialState.PRUNED,)))
        self.bar.set_postfix_str(f"best {best:.4g}, pruned {pruned}" if best is not None
                                 else f"pruned {pruned}", refresh=False)
        self.bar.update(1)


def run_study(
    spec: TuneSpec,
    out_dir: str | Path,
    trials: int,
    *,
    storage: str | None = None,
    study_name: str = DEFAULT_STUDY,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    resume: bool = False,
    prune_p: float = PRUNE_P,
    progress: bool = True,
    max_retries: int = 2,
):
    """Run trials until the study holds ``trials`` finished (complete or pruned) ones, on
    one :class:`~tracking.experiments.executor.Executor` kept for the whole study (a run
    whose worker died ``max_retries + 1`` times is a failed run); returns the study."""
    require_optuna()
    if trials < 1:
        raise UserError(f"--trials {trials}: must be >= 1")
    executor = Executor(backend, workers, address, max_retries)
    validate(spec)
    out = Path(out_dir)
    _prepare_out(out)
    with locked(out):
        optuna, study, store = open_study(out, storage, study_name, spec, resume, prune_p)
        owner = f"{socket.gethostname()}:{out.resolve()}"
        _recover(optuna, study, store, owner)
        done = finished_trials(study)
        if done >= trials:
            return study
        objective = Objective(optuna, spec, executor, out / RUNS_FILE, owner)
        callbacks: list[Any] = [optuna.study.MaxTrialsCallback(
            trials, states=(optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED))]
        bar = _Bar(optuna, trials, done) if progress else None
        if bar is not None:
            callbacks.append(bar)
        try:
            with executor:
                study.optimize(objective, n_trials=trials - done, callbacks=callbacks,
                               gc_after_trial=False)
        finally:
            if bar is not None:
                bar.bar.close()
    return study


def _best_value(study) -> float | None:
    try:
        return float(study.best_value)
    except ValueError:  # no complete trial yet
        return None
