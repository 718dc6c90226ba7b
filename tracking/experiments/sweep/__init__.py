"""Parameter sweeps and Monte Carlo over seeds, locally or on a Ray cluster."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from tqdm import tqdm

from tracking.experiments.arguments import check_option_sets, parse_sets
from tracking.experiments.executor import Executor
from tracking.experiments.sweep.execute import run_tasks
from tracking.experiments.sweep.spec import SweepSpec, Task, parse_grid, parse_names, parse_seeds
from tracking.experiments.sweep.store import SweepStore, aggregate, read_rows
from tracking.plants import make_simulator, plant_scenario
from tracking.problem.scenario import load_scenario

__all__ = ["SweepSpec", "SweepStore", "Task", "aggregate", "parse_grid", "parse_names",
           "parse_seeds", "read_rows", "run_sweep", "validate"]


def validate(spec: SweepSpec) -> None:
    """Check every configuration's scenario and options before any run starts, so a typo
    is one clear error now rather than a column of failed rows later."""
    seen = set()
    for task in spec.tasks():
        if (task.controller, task.sim, task.settings) in seen:
            continue
        seen.add((task.controller, task.sim, task.settings))
        scenario_sets, option_sets = parse_sets(task.set_items())
        scenario = plant_scenario(task.sim, load_scenario(task.scenario, scenario_sets))
        check_option_sets(option_sets)
        # building the plant checks what only it can (MuJoCo: dt against its timestep)
        make_simulator(task.sim, scenario, noise=task.noise,
                       options=option_sets.get(task.sim)).close()


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    resume: bool = False,
    retry_failed: bool = False,
    progress: bool = True,
    max_retries: int = 2,
) -> SweepStore:
    """Run every task of ``spec`` not already in ``out_dir`` on the
    :class:`~tracking.experiments.executor.Executor`, appending rows as they finish, then
    write the aggregates. A run whose worker died ``max_retries + 1`` times is a
    ``failed`` row naming the cause. Returns the store with all rows."""
    executor = Executor(backend, workers, address, max_retries)  # checks its arguments
    validate(spec)
    store = SweepStore(out_dir, spec)
    store.open(resume=resume, retry_failed=retry_failed)
    tasks = store.pending(spec.tasks())
    total = len(spec.tasks())
    if resume:
        logging.getLogger("tracking").info(
            f"sweep: resuming {out_dir}: skipping {total - len(tasks)} of {total} runs "
            f"already recorded, {len(tasks)} to run")
    bar = (tqdm(total=total, initial=total - len(tasks), unit="run", desc="sweep",
                smoothing=0.1) if progress and tasks else None)

    def on_row(row: dict[str, Any]) -> None:
        if row["task_id"] in store.rows:
            return  # recorded already (a retried run's second answer)
        store.append(row)
        if bar is not None:
            failed = sum(r.get("status") != "ok" for r in store.rows.values())
            bar.set_postfix(failed=failed, refresh=False)
            bar.update(1)

    try:
        if tasks:
            with executor:
                run_tasks(executor, tasks, on_row)
    finally:
        if bar is not None:
            bar.close()
        store.write_aggregate()
    return store
