"""Running sweep tasks (a sweep's, a tuning trial's, ``bench safety``'s) on the
:class:`~tracking.experiments.executor.Executor`: one function per task, a ``failed`` row
for a task that was lost, and GPI's policies solved before the tasks that share them.

Each worker process builds a controller once per (controller, options, scenario) and
reuses it for every seed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from typing import Any

from tracking.controllers import make_controller
from tracking.core.files import nulled_non_finite
from tracking.experiments import registry
from tracking.experiments.arguments import parse_sets
from tracking.experiments.executor import Executor
from tracking.experiments.run import run
from tracking.experiments.sweep.spec import Task
from tracking.plants import make_simulator, plant_scenario
from tracking.problem.scenario import load_scenario

METRIC_COLUMNS = [
    "tracking_error", "seed_error", "position_rmse", "max_position_error", "heading_rmse",
    "min_clearance", "collisions", "cost", "step_time_ms.mean", "step_time_ms.median",
    "step_time_ms.p99", "step_time_ms.max", "solver_failures",
]

_CONTROLLERS: dict[tuple, Any] = {}  # this process's controllers, built once each


def run_task(task: Task) -> dict[str, Any]:
    """Run one task; never raises for a failed run: the row says ``status = failed``."""
    start = time.perf_counter()
    row = _head(task)
    try:
        scenario_sets, option_sets = parse_sets(task.set_items())
        scenario = plant_scenario(task.sim, load_scenario(task.scenario, scenario_sets))
        options = option_sets.get(task.controller)
        safety = option_sets.get("safety")
        key = (task.controller, json.dumps([options, safety], sort_keys=True, default=str),
               scenario.fingerprint())
        if key not in _CONTROLLERS:
            _CONTROLLERS[key] = make_controller(task.controller, options, safety)
        controller = _CONTROLLERS[key]
        simulator = make_simulator(task.sim, scenario, noise=task.noise,
                                   options=option_sets.get(task.sim))
        try:
            result = run(scenario, simulator, controller, seed=task.seed)
        finally:
            simulator.close()
        row.update(status="ok", error="")
        for name, value in result.metrics.items():
            if isinstance(value, dict):
                row.update({f"{name}.{k}": v for k, v in value.items()})
            else:
                row[name] = value
        row.update({f"counters.{k}": v for k, v in result.counters.items()})
        own = result.controller_info.get("safety", {}).get("filter_ms")
        if own is not None:  # a safety filter's own time a step, the controller's left out
            row.update({f"filter_ms.{k}": v for k, v in own.items()})
    except Exception as exc:  # a failed run is data, and the sweep goes on
        row = failed_row(task, f"{type(exc).__name__}: {exc}")
    row["run_wall_s"] = time.perf_counter() - start
    row, found = nulled_non_finite(row)
    if found:
        row["non_finite"] = ",".join(found)  # the metrics that were NaN or infinite
    return row


def _head(task: Task) -> dict[str, Any]:
    row: dict[str, Any] = {"task_id": task.task_id, "scenario": task.scenario}
    row.update(dict(task.settings))
    row.update(controller=task.controller, sim=task.sim, noise=task.noise, seed=task.seed)
    return row


def failed_row(task: Task, cause: str) -> dict[str, Any]:
    """The row of a run that did not finish: ``status = failed`` and ``error = cause``
    (a run that raised, or whose workers died), every metric empty."""
    row = _head(task)
    row.update(status="failed", error=cause.replace("\n", " "), run_wall_s=None)
    row.update({col: None for col in METRIC_COLUMNS})
    return row


def policy_key(task: Task) -> str | None:
    """The cache file of the GPI policy ``task``'s controller will solve (its scenario as
    its plant realises it, its solver options), or None: not a GPI controller, a policy
    file given, the cache off or the policy solved already."""
    # GPI (and scipy.special with it) is imported here, not with the module: every
    # worker imports this module, and most never run GPI (0.5 s a worker start).
    from tracking.controllers.gpi.options import GPIOptions
    from tracking.controllers.gpi.policy_file import cache_path

    try:
        if not issubclass(registry.options_class(task.controller), GPIOptions):
            return None
        scenario_sets, option_sets = parse_sets(task.set_items())
        options = registry.build(task.controller, option_sets.get(task.controller))
        if options.policy or not options.cache:
            return None
        scenario = plant_scenario(task.sim, load_scenario(task.scenario, scenario_sets))
        path = cache_path(scenario, options)
    except Exception:  # the run itself will say what is wrong
        return None
    return None if path.is_file() else str(path)


def policy_batches(tasks: Sequence[Task]) -> list[list[Task]]:
    """``tasks`` in two batches: first one task per GPI policy not solved yet, then the
    rest, so workers never solve the same policy side by side (each of the rest finds
    its policy in the cache)."""
    first: dict[str, Task] = {}
    keys: dict[tuple, str | None] = {}
    for task in tasks:
        config = (task.scenario, task.controller, task.sim, task.fixed, task.settings)
        if config not in keys:
            keys[config] = policy_key(task)
        key = keys[config]
        if key is not None and key not in first:
            first[key] = task
    lead = set(id(t) for t in first.values())
    rest = [t for t in tasks if id(t) not in lead]
    return [b for b in (list(first.values()), rest) if b]


def run_tasks(executor: Executor, tasks: Sequence[Task],
              on_row: Callable[[dict[str, Any]], None]) -> None:
    """Run ``tasks`` on ``executor`` (:func:`policy_batches` first), one row each to
    ``on_row`` as it finishes: its own, or a ``failed`` row naming why it was lost."""
    for batch in policy_batches(tasks):
        executor.map(run_task, batch, key=_task_id,
                     on_done=lambda _task, row: on_row(row),
                     on_lost=lambda task, cause: on_row(failed_row(task, cause)),
                     group=_built_together)


def _task_id(task: Task) -> str:
    return task.task_id


def _built_together(task: Task) -> str:
    """What a worker builds for a task and reuses for the others of the same group (the
    controller, its solvers, policy or safe set, the scenario's world): one scenario,
    plant and controller, with the same fixed values."""
    return repr((task.scenario, task.sim, task.controller, task.fixed))


