"""The shared dynamics and cost: the report's equations, in numpy and CasADi alike."""

import math

import casadi as ca
import numpy as np

from tracking.problem.dynamics import (
    error_step,
    heading_cost,
    stage_cost,
    terminal_cost,
    unicycle_step,
    wrap_angle,
)


def test_unicycle_step_matches_hand_computed_values():
    x = np.array([1.0, 2.0, math.pi / 3])
    u = np.array([0.8, -0.5])
    nxt = unicycle_step(x, u, 0.5)
    expected = [1.0 + 0.5 * 0.8 * 0.5, 2.0 + 0.5 * 0.8 * math.sqrt(3) / 2, math.pi / 3 - 0.25]
    np.testing.assert_allclose(nxt, expected, atol=1e-15)


def test_unicycle_step_adds_noise_and_broadcasts_over_a_batch():
    x = np.zeros((4, 3))
    u = np.tile([1.0, 1.0], (4, 1))
    w = np.arange(12.0).reshape(4, 3)
    out = unicycle_step(x, u, 0.5, w)
    assert out.shape == (4, 3)
    np.testing.assert_allclose(out, np.array([0.5, 0.0, 0.5]) + w)


def test_error_step_is_the_reports_error_dynamics():
    rng = np.random.default_rng(1)
    e, u = rng.normal(size=3), rng.uniform([0, -1], [1, 1])
    ref, ref_next = rng.normal(size=3), rng.normal(size=3)
    dt = 0.5
    alpha = ref[2]
    expected = (e + dt * np.array([math.cos(e[2] + alpha) * u[0], math.sin(e[2] + alpha) * u[0],
                                   u[1]]) + (ref - ref_next))
    np.testing.assert_allclose(error_step(e, u, ref, ref_next, dt), expected, atol=1e-14)


def test_error_step_agrees_with_stepping_the_state():
    x, u = np.array([0.3, -0.2, 2.0]), np.array([0.7, 0.4])
    ref, ref_next = np.array([0.1, 0.1, 1.5]), np.array([0.4, 0.0, 1.7])
    e_next = error_step(x - ref, u, ref, ref_next, 0.5)
    np.testing.assert_allclose(e_next, unicycle_step(x, u, 0.5) - ref_next, atol=1e-14)


def test_casadi_and_numpy_give_the_same_step_and_cost():
    e, u, r, rn = ca.SX.sym("e", 3), ca.SX.sym("u", 2), ca.SX.sym("r", 3), ca.SX.sym("rn", 3)
    Q, R = np.array([[10.0, 1.0], [1.0, 5.0]]), np.array([[2.0, 0.0], [0.0, 3.0]])
    fn = ca.Function("g", [e, u, r, rn], [error_step(e, u, r, rn, 0.5),
                                          stage_cost(e, u, Q, 7.0, R)])
    rng = np.random.default_rng(2)
    ev, uv, rv, rnv = rng.normal(size=3), rng.normal(size=2), rng.normal(size=3), rng.normal(size=3)
    sym_next, sym_cost = fn(ev, uv, rv, rnv)
    np.testing.assert_allclose(np.array(sym_next).ravel(), error_step(ev, uv, rv, rnv, 0.5))
    np.testing.assert_allclose(float(sym_cost), stage_cost(ev, uv, Q, 7.0, R), rtol=1e-13)


def test_stage_cost_is_the_reports_quadratic_form():
    e, u = np.array([0.2, -0.1, 0.5]), np.array([0.6, 0.3])
    Q, R = np.array([[10.0, 2.0], [2.0, 4.0]]), np.eye(2) * 3.0
    expected = e[:2] @ Q @ e[:2] + 20.0 * (1 - math.cos(0.5)) ** 2 + u @ R @ u
    assert math.isclose(stage_cost(e, u, Q, 20.0, R, "report"), expected, rel_tol=1e-14)
    assert math.isclose(terminal_cost(e, Q, 20.0, "report"), expected - u @ R @ u,
                        rel_tol=1e-14)


def test_heading_cost_is_periodic_and_largest_facing_backwards():
    th = np.array([0.0, 2 * math.pi, math.pi, -math.pi])
    e = np.column_stack([np.zeros(4), np.zeros(4), th])
    np.testing.assert_allclose(heading_cost(e, 1.0, "report"), [0.0, 0.0, 4.0, 4.0],
                               atol=1e-12)
    np.testing.assert_allclose(heading_cost(e, 1.0), [0.0, 0.0, 2.0, 2.0], atol=1e-12)


def test_wrapped_heading_form_is_quadratic_near_zero_and_the_report_form_quartic():
    th = np.array([1e-2, 2e-2, math.pi])
    e = np.column_stack([np.zeros(3), np.zeros(3), th])
    wrapped, report = heading_cost(e, 1.0, "wrapped"), heading_cost(e, 1.0, "report")
    np.testing.assert_allclose(wrapped, [1e-4 / 2, 4e-4 / 2, 2.0], rtol=1e-4)
    np.testing.assert_allclose(report, [1e-8 / 4, 16e-8 / 4, 4.0], rtol=1e-3)
    Q, R = np.eye(2), np.eye(2)
    ev, u = np.array([0.1, 0.2, 0.4]), np.array([0.5, 0.1])
    assert math.isclose(stage_cost(ev, u, Q, 3.0, R, "wrapped"),
                        0.05 + 3.0 * (1 - math.cos(0.4)) + 0.26, rel_tol=1e-13)


def test_casadi_and_numpy_agree_on_the_wrapped_heading_form():
    e = ca.SX.sym("e", 3)
    fn = ca.Function("h", [e], [terminal_cost(e, np.eye(2), 5.0, "wrapped")])
    ev = np.array([0.3, -0.2, 2.5])
    assert math.isclose(float(fn(ev)), terminal_cost(ev, np.eye(2), 5.0, "wrapped"),
                        rel_tol=1e-13)


def test_wrap_angle_maps_to_minus_pi_to_pi():
    a = np.array([0.0, math.pi, -math.pi, 3 * math.pi, 7.0, -7.0])
    w = wrap_angle(a)
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


def test_euler_path_array_is_its_path_stacked_to_the_bit():
    from tracking.plants.prediction import EulerModel, PlantModel

    model, rng = EulerModel(), np.random.default_rng(0)
    for lead in [(), (1,), (7,), (3, 6)]:
        x, u = rng.normal(0.0, 3.0, lead + (3,)), rng.uniform(-1.0, 1.0, lead + (2,))
        for n in (1, 2, 5):
            fast = model.path_array(x, u, None, 0.5, n)
            assert fast.shape == lead + (n, 3)
            np.testing.assert_array_equal(fast, PlantModel.path_array(model, x, u, None, 0.5, n))
    # one pose against many controls, the filters' case
    x, U = rng.normal(size=3), rng.uniform(-1.0, 1.0, (40, 2))
    np.testing.assert_array_equal(model.path_array(x, U, np.zeros(2), 0.25, 3),
                                  PlantModel.path_array(model, x, U, np.zeros(2), 0.25, 3))
