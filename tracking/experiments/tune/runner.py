"""Running a trial's sweep tasks with the sweep engine's :func:`run_task`, on workers kept
for the whole study (a local process pool or Ray), so every trial does not pay for new
processes and each worker keeps the controllers it built."""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Sequence
from typing import Any

from tracking.core.errors import UserError
from tracking.experiments.sweep.execute import THREAD_ENV, _pinned_threads, run_task
from tracking.experiments.sweep.spec import Task


class Runner:
    """``with Runner(backend, workers, address) as r: rows = r.run(tasks)``: rows in the
    order of ``tasks``."""

    def __init__(self, backend: str = "local", workers: int | None = None,
                 address: str | None = None):
        if backend not in ("local", "ray"):
            raise UserError(f"--backend: unknown backend {backend!r} (local, ray)")
        self.backend, self.address = backend, address
        self.workers = workers or os.cpu_count() or 1
        self._pool: Any = None
        self._ray: Any = None
        self._remote: Any = None
        self._ray_started = False

    def __enter__(self) -> Runner:
        if self.backend == "ray":
            self._start_ray()
        elif self.workers > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            with _pinned_threads():
                self._pool = ProcessPoolExecutor(
                    max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._ray_started:
            self._ray.shutdown()
            self._ray_started = False

    def run(self, tasks: Sequence[Task]) -> list[dict[str, Any]]:
        if self._remote is not None:
            return self._ray.get([self._remote.remote(t) for t in tasks])
        if self._pool is not None:
            return list(self._pool.map(run_task, tasks))
        return [run_task(t) for t in tasks]

    def _start_ray(self) -> None:
        from tracking.experiments.sweep.execute import LOCAL_RAY_ENV, _start_local_ray

        if self.address is None and "ray" not in sys.modules:
            os.environ[LOCAL_RAY_ENV] = "0"
        try:
            import ray
        except ImportError:
            raise UserError("--backend ray: Ray is not installed "
                            "(pip install 'tracking[ray]')") from None
        self._ray = ray
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"log_to_driver": False,
                                      "logging_level": logging.WARNING,  # our own progress
                                      "runtime_env": {"env_vars": dict(THREAD_ENV)}}
            if self.address is None:  # a local instance on loopback only, checked
                _start_local_ray(ray, self.workers, kwargs)
            else:
                ray.init(address=self.address, include_dashboard=False, **kwargs)
            self._ray_started = True
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
