"""The metrics of one run (docs/metrics.md), computed from its arrays."""

from __future__ import annotations

from typing import Any

import numpy as np

from tracking.problem.dynamics import error_state, stage_cost
from tracking.problem.scenario import Scenario


def tracking_errors(states: np.ndarray, refs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-row position error ‖p - r‖ [m] and wrapped heading error θ - α [rad]."""
    e = error_state(states, refs)
    return np.hypot(e[:, 0], e[:, 1]), e[:, 2]


def tracking_error(states: np.ndarray, refs: np.ndarray) -> float:
    """Σ_{k=1..K} ‖p_k - r_k‖ + |wrap(θ_k - α_k)|: state and reference at the same time."""
    pos, head = tracking_errors(states[1:], refs[1:])
    return float(np.sum(pos + np.abs(head)))


def seed_error(states: np.ndarray, refs: np.ndarray) -> float:
    """The report's lagged figure: Σ_{k=0..K-1} ‖p_{k+1} - r_k‖ + |wrap(θ_{k+1} - α_k)|."""
    pos, head = tracking_errors(states[1:], refs[:-1])
    return float(np.sum(pos + np.abs(head)))


def discounted_cost(scenario: Scenario, states, refs, controls) -> float:
    """Σ_{k=0..K-1} γ^k ℓ(e_k, u_k), the realised value of the report's objective."""
    c = scenario.cost
    K = len(controls)
    e = error_state(states[:K], refs[:K])
    stage = stage_cost(e, controls, c.Q_matrix, c.q, c.R_matrix, c.heading)
    return float(np.sum(c.gamma ** np.arange(K) * stage))


def timing_ms(step_times_s: np.ndarray) -> dict[str, float]:
    ms = np.asarray(step_times_s, dtype=float) * 1e3
    if ms.size == 0:
        return {"mean": 0.0, "median": 0.0, "p99": 0.0, "max": 0.0}
    return {
        "mean": float(ms.mean()),
        "median": float(np.median(ms)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
    }


def compute_metrics(
    scenario: Scenario,
    states: np.ndarray,
    refs: np.ndarray,
    controls: np.ndarray,
    step_times_s: np.ndarray,
    collided: np.ndarray,
    solver_failures: int = 0,
) -> dict[str, Any]:
    """Every metric of docs/metrics.md. ``states``/``refs`` have K+1 rows (k = 0..K), ``controls``,
    ``step_times_s`` and ``collided`` K rows (``collided[k]``: the step into state k+1)."""
    pos, head = tracking_errors(states[1:], refs[1:])
    clear = scenario.arena.clearance(states[1:, :2], scenario.robot.radius)
    return {
        "tracking_error": tracking_error(states, refs),
        "seed_error": seed_error(states, refs),
        "position_rmse": float(np.sqrt(np.mean(pos**2))),
        "max_position_error": float(pos.max()),
        "heading_rmse": float(np.sqrt(np.mean(head**2))),
        "min_clearance": float(clear.min()),
        "collisions": int(np.count_nonzero(collided)),
        "cost": discounted_cost(scenario, states, refs, controls),
        "step_time_ms": timing_ms(step_times_s),
        "solver_failures": int(solver_failures),
    }
