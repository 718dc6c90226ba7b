"""Running a sweep's tasks: one function per task, and backends that stream rows back.

Each worker process builds a controller once per (controller, options, scenario) and
reuses it for every seed; BLAS/OpenMP threads are pinned to one per worker, since the
workers themselves use the cores.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from tracking.core.files import nulled_non_finite
from tracking.experiments.sweep.spec import Task

THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "BLIS_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
}

METRIC_COLUMNS = [
    "tracking_error", "seed_error", "position_rmse", "max_position_error", "heading_rmse",
    "min_clearance", "collisions", "cost", "step_time_ms.mean", "step_time_ms.median",
    "step_time_ms.p99", "step_time_ms.max", "solver_failures",
]

_CONTROLLERS: dict[tuple, Any] = {}  # this process's controllers, built once each


def run_task(task: Task) -> dict[str, Any]:
    """Run one task; never raises for a failed run: the row says ``status = failed``."""
    from tracking.controllers import make_controller
    from tracking.experiments.arguments import parse_sets
    from tracking.experiments.run import run
    from tracking.plants import make_simulator, plant_scenario
    from tracking.problem.scenario import load_scenario

    start = time.perf_counter()
    row: dict[str, Any] = {"task_id": task.task_id, "scenario": task.scenario}
    row.update(dict(task.settings))
    row.update(controller=task.controller, sim=task.sim, noise=task.noise, seed=task.seed)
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
    except Exception as exc:  # a failed run is data, and the sweep goes on
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}".replace("\n", " "))
        for col in METRIC_COLUMNS:
            row.setdefault(col, None)
    row["run_wall_s"] = time.perf_counter() - start
    row, found = nulled_non_finite(row)
    if found:
        row["non_finite"] = ",".join(found)  # the metrics that were NaN or infinite
    return row


@contextlib.contextmanager
def _pinned_threads() -> Iterator[None]:
    """Set one thread per BLAS/OpenMP pool in the environment that workers inherit."""
    old = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update(THREAD_ENV)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_local(tasks: Sequence[Task], workers: int,
              on_row: Callable[[dict[str, Any]], None]) -> None:
    """A process pool of ``workers`` (in this process when 1); rows as runs finish."""
    if workers <= 1:
        for task in tasks:
            on_row(run_task(task))
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    with _pinned_threads():
        pool = ProcessPoolExecutor(max_workers=workers,
                                   mp_context=multiprocessing.get_context("spawn"))
    try:
        # Keep a bounded number in flight so an interrupted sweep leaves little undone.
        pending, queue = set(), list(tasks)
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                pending.add(pool.submit(run_task, queue.pop(0)))
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                on_row(fut.result())
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


LOCAL_RAY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": Ray keeps a local node on loopback


def _start_local_ray(ray: Any, workers: int, kwargs: dict[str, Any]) -> None:
    """Start a Ray instance on this machine reachable on loopback only: every Ray process
    binds 127.0.0.1, and there is no dashboard.

    On Linux Ray replaces a loopback ``_node_ip_address`` with the host's address unless
    its cluster mode is off (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, read when Ray is
    imported; :func:`run_ray` sets it before importing Ray). The node's address is checked
    after the start, and a non-loopback node is shut down at once."""
    from tracking.core.errors import UserError

    constants = getattr(getattr(ray, "_private", None), "ray_constants", None)
    if getattr(constants, "ENABLE_RAY_CLUSTER", False):
        raise UserError("--backend ray: Ray was imported in this process before the sweep "
                        f"with cluster mode on; set {LOCAL_RAY_ENV}=0 before importing Ray "
                        "for a local instance on loopback, or pass --address of a cluster")
    ray.init(num_cpus=workers, include_dashboard=False, _node_ip_address="127.0.0.1", **kwargs)
    addresses = {node.get("NodeManagerAddress") for node in ray.nodes()}
    if addresses != {"127.0.0.1"}:
        ray.shutdown()
        raise UserError(f"--backend ray: the local Ray node came up on {sorted(addresses)}, "
                        "not on loopback only; it was shut down")


def run_ray(tasks: Sequence[Task], workers: int, address: str | None,
            on_row: Callable[[dict[str, Any]], None]) -> None:
    """Submit the tasks to a Ray cluster at ``address``, or to a local instance started
    here on loopback with ``workers`` CPUs (:func:`_start_local_ray`) when no address is
    given; rows as runs finish. Ray's ports have no authentication by default: a cluster
    on a network is open to anyone who reaches it."""
    if address is None and "ray" not in sys.modules:
        os.environ[LOCAL_RAY_ENV] = "0"
    try:
        import ray
    except ImportError:
        from tracking.core.errors import UserError

        raise UserError("--backend ray: Ray is not installed "
                        "(pip install 'tracking[ray]')") from None
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {"log_to_driver": False,
                                  "runtime_env": {"env_vars": dict(THREAD_ENV)}}
        if address is None:
            _start_local_ray(ray, workers, kwargs)
        else:
            ray.init(address=address, **kwargs)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                on_row(ray.get(ref))
    finally:
        if started_here:
            ray.shutdown()
