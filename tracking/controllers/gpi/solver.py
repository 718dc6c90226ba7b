"""Generalized policy iteration (and plain value iteration) on a :class:`Problem`.

GPI alternates

* **policy improvement** over all controls: one Bellman backup of every state with the
  greedy control (computed with BLAS products per time slice and heading node), which also
  gives the Bellman residual, and
* ``eval_sweeps`` **policy-evaluation** sweeps: backups under the current policy only,
  through its sparse transition matrix.

Every sweep runs backwards in time and uses the slice it has just updated (Gauss-Seidel in
t): the value flows through the whole period in one sweep, so a sweep contracts the error
of most slices by far more than γ. It stops when the residual of an improvement sweep is
at most ``tolerance`` (max-norm, cost units), or when the policy no longer changes and an
evaluation sweep moves the values by at most ``tolerance``; ``max_iterations`` caps the
improvement steps. ``method = "vi"`` runs improvement sweeps only (value iteration).
"""

from __future__ import annotations

import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tracking.controllers.gpi.blas import blas_threads
from tracking.controllers.gpi.problem import Problem

# progress(iteration, residual, phase) after every sweep; phase is "improve" or "evaluate".
Progress = Callable[[int, float, str], None]


@dataclass
class Solution:
    """A solved problem: the value function, the greedy policy and how it was reached."""

    values: np.ndarray  # (T, nx, ny, nθ)
    policy: np.ndarray  # (T, nx, ny, nθ) control index v·nω + ω, int16
    iterations: int  # improvement steps
    eval_sweeps: int  # policy-evaluation sweeps in total
    residual: float  # Bellman residual of the last improvement sweep
    converged: bool
    stop_reason: str
    solve_time_s: float
    residuals: list[float] = field(default_factory=list)
    policy_changes: list[int] = field(default_factory=list)
    peak_rss_bytes: int = 0

    def info(self) -> dict:
        return {
            "iterations": self.iterations, "eval_sweeps": self.eval_sweeps,
            "residual": self.residual, "converged": self.converged,
            "stop_reason": self.stop_reason, "solve_time_s": self.solve_time_s,
            "residuals": list(map(float, self.residuals)),
            "policy_changes": list(map(int, self.policy_changes)),
            "peak_rss_bytes": int(self.peak_rss_bytes),
        }


def improvement_sweep(problem: Problem, V: np.ndarray, policy: np.ndarray) -> tuple[float, int]:
    """Greedy backup of every slice, backwards in time, in place. Returns the residual
    max |V_new - V_old| and the number of states whose control changed."""
    residual, changed = 0.0, 0
    for t in reversed(range(problem.grid.period)):
        Vn, vfar = problem.next_values(V, t)
        value, pol = problem.improve_slice(t, Vn, vfar)
        residual = max(residual, float(np.max(np.abs(value - V[t]))))
        changed += int(np.count_nonzero(pol != policy[t]))
        V[t], policy[t] = value, pol
    return residual, changed


def evaluation_sweep(problem: Problem, V: np.ndarray, pm) -> float:
    """Backup of every slice under the policy of ``pm``, backwards in time, in place."""
    delta = 0.0
    for t in reversed(range(problem.grid.period)):
        Vn, vfar = problem.next_values(V, t)
        value = problem.evaluate_slice(t, Vn, vfar, pm)
        delta = max(delta, float(np.max(np.abs(value - V[t]))))
        V[t] = value
    return delta


def solve(problem: Problem, progress: Progress | None = None,
          V0: np.ndarray | None = None) -> Solution:
    """Solve ``problem`` by GPI (or VI, per ``options.method``) from ``V0`` (default: the
    state cost, a lower bound of the value)."""
    o = problem.options
    g = problem.grid
    start = time.perf_counter()
    V = np.array(problem.state_cost if V0 is None else V0, dtype=float, copy=True)
    policy = np.full(g.shape, -1, dtype=np.int16)
    residuals, changes = [], []
    sweeps, converged, reason = 0, False, f"max_iterations = {o.max_iterations} reached"
    residual = float("inf")
    it = 0
    with blas_threads(1):
        for it in range(1, o.max_iterations + 1):
            residual, changed = improvement_sweep(problem, V, policy)
            residuals.append(residual)
            changes.append(changed)
            if progress:
                progress(it, residual, "improve")
            if residual <= o.tolerance:
                converged, reason = True, f"Bellman residual {residual:.3g} <= {o.tolerance:g}"
                break
            if o.method != "gpi" or o.eval_sweeps == 0:
                continue
            pm = problem.policy_matrices(policy)
            delta = float("inf")
            for _ in range(o.eval_sweeps):
                delta = evaluation_sweep(problem, V, pm)
                sweeps += 1
                if progress:
                    progress(it, delta, "evaluate")
                if delta <= o.tolerance:
                    break
            del pm
            if changed == 0 and delta <= o.tolerance:
                converged, reason = True, (f"policy unchanged and evaluated to "
                                           f"{delta:.3g} <= {o.tolerance:g}")
                break
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return Solution(
        values=V, policy=policy, iterations=it, eval_sweeps=sweeps, residual=residual,
        converged=converged, stop_reason=reason, solve_time_s=time.perf_counter() - start,
        residuals=residuals, policy_changes=changes, peak_rss_bytes=peak,
    )
