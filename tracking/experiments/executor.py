"""The one executor of sweeps, tuning studies and ``bench safety``: jobs run in this
process (one worker), on local worker processes, or on Ray, and survive dead workers.

``with Executor(backend, workers, address, max_retries) as ex: ex.map(fn, jobs, ...)``
runs ``fn(job)`` for every job and hands each result to ``on_done`` as it finishes; the
workers live as long as the ``with`` block, so each keeps what it built (a sweep's
controllers) from one ``map`` to the next.

* Threads: BLAS/OpenMP pools are pinned to one thread per worker (:data:`THREAD_ENV`),
  since the workers themselves use the cores.
* Local workers are processes this module supervises, one job at a time each. A worker
  that dies (the OOM killer, a preempted node, ``kill -9``) is replaced and its job runs
  again; a job whose worker dies ``max_retries + 1`` times goes to ``on_lost`` with the
  cause (``"worker died (signal 9) 3 times"``), and the others go on. The workers'
  messages on the ``tracking`` logger reach this process's logger.
* Ray: a cluster at ``address``, or a local instance started here on loopback only
  (:func:`start_local_ray`); tasks are retried by Ray ``max_retries`` times when their
  worker dies.
* Every job has a stable id (``key(job)``): a job that was retried hands one result.
* ``group(job)`` (optional) names what a job builds that its group's other jobs reuse (a
  sweep's controller for one scenario and plant): a local worker takes its group's next
  job first, then a group no other worker is on, so each group is built in as few
  workers as it can be.

Test hook: a worker about to run a job whose id is in ``$TRACKING_TEST_KILL`` (a comma
list) kills itself with SIGKILL, every time; one in ``$TRACKING_TEST_KILL_ONCE`` (``*``: every
job) does so on its first attempt only, which it marks with a file named after the id in
the folder ``$TRACKING_TEST_KILL_MARKER``.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from multiprocessing.connection import Connection, wait
from typing import Any

from tracking.core.errors import UserError

THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "BLIS_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
}
LOCAL_RAY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": Ray keeps a local node on loopback
KILL_ENV, KILL_ONCE_ENV = "TRACKING_TEST_KILL", "TRACKING_TEST_KILL_ONCE"
KILL_MARKER_ENV = "TRACKING_TEST_KILL_MARKER"
BACKENDS = ("local", "ray")

Done = Callable[[Any, Any], None]  # (job, result)
Lost = Callable[[Any, str], None]  # (job, cause)


@contextlib.contextmanager
def pinned_threads() -> Iterator[None]:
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


def fault_hook(ident: str) -> None:
    """The test hook (see the module's docstring): SIGKILL this process before run
    ``ident`` when the environment names it."""
    if not ident:
        return
    if ident in os.environ.get(KILL_ENV, "").split(","):
        os.kill(os.getpid(), signal.SIGKILL)
    once = os.environ.get(KILL_ONCE_ENV, "").split(",")
    if ident in once or "*" in once:
        try:
            with open(os.path.join(os.environ[KILL_MARKER_ENV], ident), "x"):
                pass
        except FileExistsError:
            return
        os.kill(os.getpid(), signal.SIGKILL)


def death_cause(exitcode: int | None) -> str:
    """How a worker process ended: ``signal 9`` or ``exit code 1``."""
    if exitcode is not None and exitcode < 0:
        return f"signal {-exitcode}"
    return f"exit code {exitcode}"


class Executor:
    """Runs jobs on ``workers`` (in this process when 1 and the backend is local)."""

    def __init__(self, backend: str = "local", workers: int | None = None,
                 address: str | None = None, max_retries: int = 2):
        if backend not in BACKENDS:
            raise UserError(f"--backend: unknown backend {backend!r} (local, ray)")
        if max_retries < 0:
            raise UserError(f"--max-retries {max_retries}: must be >= 0")
        self.backend, self.address, self.max_retries = backend, address, max_retries
        self.workers = workers or os.cpu_count() or 1
        self._impl: _Inline | _LocalPool | _RayPool | None = None

    def __enter__(self) -> Executor:
        if self.backend == "ray":
            self._impl = _RayPool(self.workers, self.address, self.max_retries)
        elif self.workers > 1:
            self._impl = _LocalPool(self.workers, self.max_retries)
        else:
            self._impl = _Inline()
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        """Stop the workers: once their jobs are done, or at once when the block ends
        with an exception (Ctrl-C)."""
        if self._impl is not None:
            self._impl.close(now=exc_type is not None)
            self._impl = None

    def map(self, fn: Callable[[Any], Any], jobs: Iterable[Any], *, key: Callable[[Any], str],
            on_done: Done, on_lost: Lost, group: Callable[[Any], Any] | None = None) -> None:
        """Run ``fn(job)`` for every job (``fn`` importable by name: it goes to other
        processes); ``on_done(job, result)`` as each finishes, once per ``key(job)``;
        ``on_lost(job, cause)`` for a job that raised or whose workers all died. ``group``:
        see the module docstring (local workers only)."""
        if self._impl is None:
            raise RuntimeError("Executor.map outside its `with` block")
        seen: set[str] = set()

        def once(callback: Callable[[Any, Any], None]) -> Callable[[Any, Any], None]:
            def call(job: Any, value: Any) -> None:
                ident = key(job)
                if ident not in seen:
                    seen.add(ident)
                    callback(job, value)
            return call

        self._impl.map(fn, list(jobs), key, once(on_done), once(on_lost), group)


class _Inline:
    """One worker: this process (a test's monkeypatched registry is seen)."""

    def map(self, fn, jobs, key, on_done: Done, on_lost: Lost, group=None) -> None:
        for job in jobs:
            try:
                result = fn(job)
            except Exception as exc:
                on_lost(job, f"{type(exc).__name__}: {exc}".replace("\n", " "))
            else:
                on_done(job, result)

    def close(self, now: bool = False) -> None:
        pass


class _PipeLog(logging.Handler):
    """A worker's ``tracking`` messages, sent to the parent over the worker's pipe."""

    def __init__(self, conn: Connection):
        super().__init__()
        self.conn = conn

    def emit(self, record: logging.LogRecord) -> None:
        with contextlib.suppress(Exception):
            self.conn.send(("log", None, (record.name, record.levelno, record.getMessage())))


def _worker(conn: Connection, log_level: int) -> None:
    """A local worker: jobs from the pipe, one at a time, results back on it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    log = logging.getLogger("tracking")
    log.setLevel(log_level)
    log.propagate = False
    log.handlers[:] = [_PipeLog(conn)]
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        fn, job, ident = msg
        fault_hook(ident)
        try:
            out = ("done", ident, fn(job))
        except Exception as exc:
            out = ("error", ident, f"{type(exc).__name__}: {exc}".replace("\n", " "))
        try:
            conn.send(out)
        except (EOFError, OSError):
            return
        except Exception as exc:  # a result that does not pickle
            conn.send(("error", ident, f"result not sendable: {type(exc).__name__}: {exc}"))


class _Slot:
    """One supervised worker process and the job it runs (None: idle)."""

    def __init__(self, ctx: Any, log_level: int):
        self.conn, child = ctx.Pipe()
        with pinned_threads():
            self.proc = ctx.Process(target=_worker, args=(child, log_level), daemon=True)
            self.proc.start()
        child.close()
        self.job: tuple[str, Any] | None = None
        self.group: Any = None  # the group of its last job

    def stop(self, now: bool = False) -> None:
        with contextlib.suppress(OSError):
            self.conn.send(None)
        self.proc.join(timeout=0 if now else 5)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self.conn.close()


class _LocalPool:
    """Worker processes (spawned: a clean interpreter each) supervised by this one."""

    def __init__(self, workers: int, max_retries: int):
        self.ctx = multiprocessing.get_context("spawn")
        self.max_retries = max_retries
        self.log_level = logging.getLogger("tracking").getEffectiveLevel()
        self.slots = [_Slot(self.ctx, self.log_level) for _ in range(workers)]

    def close(self, now: bool = False) -> None:
        for slot in self.slots:
            slot.stop(now)
        self.slots = []

    def map(self, fn, jobs, key, on_done: Done, on_lost: Lost, group=None) -> None:
        queue: deque[Any] = deque(jobs)
        deaths: dict[str, int] = {}
        groups = None if group is None else {key(job): group(job) for job in jobs}
        while queue or any(s.job is not None for s in self.slots):
            for slot in self.slots:
                if slot.job is None and queue:
                    job = self._next(queue, slot, groups, key)
                    slot.job = (key(job), job)
                    try:
                        slot.conn.send((fn, job, key(job)))
                    except OSError:
                        pass  # it died: seen through its sentinel below
            busy = [s for s in self.slots if s.job is not None]
            wait([s.conn for s in busy] + [s.proc.sentinel for s in self.slots])
            for i, slot in enumerate(self.slots):
                alive = slot.proc.is_alive()  # before reading: a dead one's last words count
                self._read(slot, on_done, on_lost)
                if not alive:
                    self._replace(i, queue, deaths, on_lost)

    def _next(self, queue: deque, slot: _Slot, groups: dict | None, key) -> Any:
        """The job ``slot`` runs next, taken from ``queue``: the first of its last job's
        group, else the first of a group no other slot is on, else the first (``groups``:
        each job's group by its key)."""
        if groups is None:
            return queue.popleft()
        taken = {s.group for s in self.slots if s is not slot}
        pick = None
        for i, job in enumerate(queue):
            g = groups[key(job)]
            if g == slot.group:
                pick = i
                break
            if pick is None and g not in taken:
                pick = i
        job = queue[pick or 0]
        del queue[pick or 0]
        slot.group = groups[key(job)]
        return job

    def _read(self, slot: _Slot, on_done: Done, on_lost: Lost) -> None:
        """Handle every message waiting on ``slot``'s pipe."""
        while True:
            try:
                if not slot.conn.poll():
                    return
                kind, ident, value = slot.conn.recv()
            except (EOFError, OSError):
                return
            if kind == "log":
                name, level, text = value
                logging.getLogger(name).log(level, text)
                continue
            if slot.job is not None and slot.job[0] == ident:
                job = slot.job[1]
                slot.job = None
                (on_done if kind == "done" else on_lost)(job, value)

    def _replace(self, i: int, queue: deque, deaths: dict[str, int], on_lost: Lost) -> None:
        """Start a worker in place of dead slot ``i``; its job runs again, or is lost
        after ``max_retries`` retries."""
        slot = self.slots[i]
        slot.proc.join()
        cause = death_cause(slot.proc.exitcode)
        slot.conn.close()
        if slot.job is not None:
            ident, job = slot.job
            deaths[ident] = deaths.get(ident, 0) + 1
            if deaths[ident] > self.max_retries:
                times = "once" if deaths[ident] == 1 else f"{deaths[ident]} times"
                on_lost(job, f"worker died ({cause}) {times}")
            else:
                logging.getLogger("tracking").warning(
                    f"executor: a worker died ({cause}) during run {ident}; running it "
                    f"again (retry {deaths[ident]} of {self.max_retries})")
                queue.appendleft(job)
        self.slots[i] = _Slot(self.ctx, self.log_level)


def start_local_ray(ray: Any, workers: int, kwargs: dict[str, Any]) -> None:
    """Start a Ray instance on this machine reachable on loopback only: every Ray process
    binds 127.0.0.1, and there is no dashboard.

    On Linux Ray replaces a loopback ``_node_ip_address`` with the host's address unless
    its cluster mode is off (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, read when Ray is
    imported; :class:`Executor` sets it before importing Ray). The node's address is
    checked after the start, and a non-loopback node is shut down at once."""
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


def _ray_job(fn: Callable[[Any], Any], job: Any, ident: str) -> Any:
    fault_hook(ident)
    return fn(job)


class _RayPool:
    """A Ray cluster at ``address``, or a local instance on loopback with ``workers``
    CPUs. Ray's ports have no authentication by default: a cluster on a network is open
    to anyone who reaches it."""

    def __init__(self, workers: int, address: str | None, max_retries: int):
        if address is None and "ray" not in sys.modules:
            os.environ[LOCAL_RAY_ENV] = "0"
        try:
            import ray
        except ImportError:
            raise UserError("--backend ray: Ray is not installed "
                            "(pip install 'tracking[ray]')") from None
        self.ray, self.max_retries, self.started = ray, max_retries, False
        if not ray.is_initialized():
            # Ray's workers (on other nodes too) get this process's TRACKING_* variables:
            # the controller plugins named on the command line, the test hook.
            env = dict(THREAD_ENV)
            env.update({k: v for k, v in os.environ.items() if k.startswith("TRACKING_")})
            kwargs: dict[str, Any] = {"log_to_driver": False,
                                      "logging_level": logging.WARNING,  # our own progress
                                      "runtime_env": {"env_vars": env}}
            if address is None:
                start_local_ray(ray, workers, kwargs)
            else:
                ray.init(address=address, include_dashboard=False, **kwargs)
            self.started = True
        self.remote = ray.remote(num_cpus=1, max_retries=max_retries,
                                 retry_exceptions=False)(_ray_job)

    def close(self, now: bool = False) -> None:
        if self.started:
            self.ray.shutdown()
            self.started = False

    def map(self, fn, jobs, key, on_done: Done, on_lost: Lost, group=None) -> None:
        errors = self.ray.exceptions
        pending = {self.remote.remote(fn, job, key(job)): job for job in jobs}
        while pending:
            done, _ = self.ray.wait(list(pending), num_returns=1)
            for ref in done:
                job = pending.pop(ref)
                try:
                    result = self.ray.get(ref)
                except errors.RayTaskError as exc:  # fn raised
                    cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                    on_lost(job, f"{type(cause).__name__}: {cause}".replace("\n", " "))
                except errors.RayError as exc:  # the worker or its node died
                    times = self.max_retries + 1
                    on_lost(job, f"worker died ({type(exc).__name__}) "
                                 f"{'once' if times == 1 else f'{times} times'}")
                else:
                    on_done(job, result)


__all__ = ["BACKENDS", "Executor", "LOCAL_RAY_ENV", "THREAD_ENV", "death_cause",
           "pinned_threads", "start_local_ray", "fault_hook"]
