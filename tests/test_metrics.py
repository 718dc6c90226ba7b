"""Every metric of docs/metrics.md on hand-made trajectories."""

import math

import numpy as np
import pytest

from tracking.problem.dynamics import stage_cost
from tracking.problem.metrics import compute_metrics, discounted_cost, seed_error, tracking_error
from tracking.problem.scenario import load_scenario


@pytest.fixture
def sc():
    return load_scenario("lissajous")


def _metrics(sc, states, refs, controls=None, collided=None, times=None, failures=0):
    K = len(states) - 1
    controls = np.zeros((K, 2)) if controls is None else controls
    collided = np.zeros(K, bool) if collided is None else collided
    times = np.full(K, 1e-3) if times is None else times
    return compute_metrics(sc, states, refs, controls, times, collided, failures)


def test_perfect_tracking_scores_zero_here_and_102_05_on_the_reports_lagged_formula(sc):
    refs = sc.reference.sample(np.arange(sc.steps + 1))
    assert tracking_error(refs, refs) == 0.0
    assert seed_error(refs, refs) == pytest.approx(102.05, abs=0.01)


def test_tracking_error_compares_same_time_and_skips_the_start(sc):
    refs = np.zeros((3, 3))
    states = np.array([[9.0, 9.0, 3.0], [3.0, 4.0, 0.0], [0.0, 0.0, 0.5]])
    assert tracking_error(states, refs) == pytest.approx(5.0 + 0.5)


def test_seed_error_compares_the_next_state_with_the_current_reference(sc):
    refs = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    states = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])  # perfect
    assert seed_error(states, refs) == pytest.approx(2.0)  # one metre lag per step


def test_heading_errors_are_wrapped(sc):
    refs = np.array([[0.0, 0.0, math.pi - 0.1], [0.0, 0.0, math.pi - 0.1]])
    states = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -math.pi + 0.1]])
    m = _metrics(sc, states, refs)
    assert m["tracking_error"] == pytest.approx(0.2)
    assert m["heading_rmse"] == pytest.approx(0.2)


def test_rmse_max_and_clearance_on_a_hand_made_path(sc):
    refs = np.zeros((4, 3))
    states = np.array([[0, 0, 0], [0.3, 0.4, 0], [0.0, 1.0, 0], [-2.0, -1.6, 0]], float)
    m = _metrics(sc, states, refs)
    d = np.array([0.5, 1.0, math.hypot(2.0, 1.6)])
    assert m["position_rmse"] == pytest.approx(math.sqrt(np.mean(d**2)))
    assert m["max_position_error"] == pytest.approx(d.max())
    # (-2, -1.6) is 0.4 from C1's centre: 0.1 m inside it
    assert m["min_clearance"] == pytest.approx(-0.1)


def test_clearance_counts_the_walls_and_the_footprint():
    sc = load_scenario("lissajous", {"robot.radius": 0.2})
    refs = np.zeros((2, 3))
    states = np.array([[0.0, 0.0, 0.0], [2.9, 0.0, 0.0]])
    assert _metrics(sc, states, refs)["min_clearance"] == pytest.approx(0.1 - 0.2)


def test_collisions_count_flagged_steps_and_failures_pass_through(sc):
    refs, states = np.zeros((4, 3)), np.zeros((4, 3))
    m = _metrics(sc, states, refs, collided=np.array([True, False, True]), failures=3)
    assert m["collisions"] == 2 and m["solver_failures"] == 3


def test_cost_is_the_discounted_sum_of_stage_costs(sc):
    refs = np.zeros((3, 3))
    states = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, math.pi], [5.0, 5.0, 0.0]])
    controls = np.array([[1.0, 0.0], [0.5, -1.0]])
    Q, R, q, g = sc.cost.Q_matrix, sc.cost.R_matrix, sc.cost.q, sc.cost.gamma
    e = np.column_stack([states[:2, :2], np.array([0.0, -math.pi])])
    expected = stage_cost(e[0], controls[0], Q, q, R) + g * stage_cost(e[1], controls[1], Q, q, R)
    assert discounted_cost(sc, states, refs, controls) == pytest.approx(expected)
    # the default cost: Q = 10I, q = 10 with the wrapped heading 1 − cos θ̃, R = 0.1I
    assert expected == pytest.approx(10 + 0.1 + 0.9 * (40 + 10 * 2 + 0.125))


def test_step_times_are_reported_in_milliseconds(sc):
    times = np.array([0.001, 0.002, 0.003, 0.010])
    m = _metrics(sc, np.zeros((5, 3)), np.zeros((5, 3)), times=times)
    t = m["step_time_ms"]
    assert t["mean"] == pytest.approx(4.0) and t["median"] == pytest.approx(2.5)
    assert t["max"] == pytest.approx(10.0) and 3.0 < t["p99"] <= 10.0
