"""Generalized policy iteration on the discretised (time, error) problem.

``solve_policy(scenario, options)`` builds the :class:`~tracking.controllers.gpi.problem.Problem`,
solves it (:func:`~tracking.controllers.gpi.solver.solve`) and returns the
:class:`~tracking.controllers.gpi.policy_file.PolicyData` a controller uses; ``obtain_policy`` adds
the policy file and the cache.
"""

from __future__ import annotations

import logging
import sys
import time

from tracking.controllers.gpi.options import GPIOptions
from tracking.controllers.gpi.policy_file import (
    PolicyData,
    cache_path,
    check_compatible,
    load_policy,
    save_policy,
)
from tracking.controllers.gpi.problem import Problem, fit_grid
from tracking.controllers.gpi.solver import Progress, Solution, solve
from tracking.problem.scenario import Scenario


def fitted_options(scenario: Scenario, options: GPIOptions) -> tuple[GPIOptions, str | None]:
    """:func:`~tracking.controllers.gpi.problem.fit_grid`, its line (if any) logged as a
    warning on the ``tracking`` logger."""
    fitted, note = fit_grid(scenario, options)
    if note:
        logging.getLogger("tracking").warning(note)
    return fitted, note


def solve_policy(scenario: Scenario, options: GPIOptions, progress: Progress | None = None,
                 reduced: str | None = None) -> tuple[PolicyData, Solution, Problem]:
    """Build and solve the problem; package the result as :class:`PolicyData`. ``reduced``:
    the line of :func:`fitted_options` when ``options`` is an automatically reduced grid
    (kept in the policy's info as ``grid_reduced``)."""
    start = time.perf_counter()
    problem = Problem(scenario, options)
    build_s = time.perf_counter() - start
    sol = solve(problem, progress)
    info = sol.info()
    info["build_time_s"] = build_s
    info["total_time_s"] = time.perf_counter() - start
    info["memory_estimate_bytes"] = problem.memory_estimate
    info["n_states"] = problem.grid.n_states
    info["n_controls"] = problem.grid.n_controls
    if reduced:
        info["grid_reduced"] = reduced
    data = PolicyData(
        grid=problem.grid, values=sol.values, policy=sol.policy,
        far_value=problem.far_value, terminal_value=problem.terminal_value,
        fingerprint=scenario.fingerprint(), solver_options=options.solver_dict(), info=info,
    )
    return data, sol, problem


def tqdm_progress(desc: str = "gpi solve", disable: bool | None = None):
    """A tqdm bar over improvement steps showing the residual; returns (callback, bar)."""
    from tqdm import tqdm

    bar = tqdm(desc=desc, unit="it", disable=disable, file=sys.stderr, leave=False)

    def callback(iteration: int, residual: float, phase: str) -> None:
        if phase == "improve":
            bar.update(1)
        bar.set_postfix_str(f"{phase} residual {residual:.3g}")

    return callback, bar


def obtain_policy(scenario: Scenario, options: GPIOptions) -> tuple[PolicyData, GPIOptions, str]:
    """The policy for a run: from ``options.policy`` when given (checked against the
    scenario and grid), else from the cache, else solved now (and cached). Returns the
    data, the effective options and where the policy came from. A default grid over
    ``gpi.max_memory_gb`` is reduced first (:func:`fitted_options`); the cache key is the
    reduced grid's."""
    if options.policy:
        data = load_policy(options.policy)
        opts = check_compatible(data, options.policy, scenario, options)
        return data, opts, options.policy
    options, reduced = fitted_options(scenario, options)
    path = cache_path(scenario, options)
    if options.cache and path.is_file():
        try:
            data = load_policy(path)
            opts = check_compatible(data, path, scenario, options)
            if reduced:
                data.info["grid_reduced"] = reduced
            return data, opts, f"cache {path}"
        except Exception as exc:  # a damaged cache entry is ours: say so and solve again
            print(f"gpi: ignoring cached policy {path}: {exc}", file=sys.stderr)
    log = logging.getLogger("tracking")
    where = f"caching it at {path}" if options.cache else "not caching it (gpi.cache=false)"
    log.info(f"gpi: solving the policy for scenario {scenario.name} (no solved one for this "
             f"scenario and grid yet), {where}")
    callback, bar = tqdm_progress(disable=None if log.isEnabledFor(logging.INFO) else True)
    try:
        data, _, _ = solve_policy(scenario, options, callback, reduced)
    finally:
        bar.close()
    source = "solved"
    if options.cache:
        try:
            save_policy(path, data)
            source = f"solved, cached at {path}"
        except OSError as exc:
            print(f"gpi: could not cache the policy at {path}: {exc}", file=sys.stderr)
    return data, options, source


__all__ = ["GPIOptions", "PolicyData", "Problem", "Solution", "fitted_options",
           "obtain_policy", "solve", "solve_policy", "tqdm_progress"]
