"""``cost.heading``: one definition of the heading term (tracking/problem/dynamics.py) that CEC, GPI
and the metrics all honour. Real CasADi solves and a real (tiny) GPI solve."""

from __future__ import annotations

import math

import numpy as np

from tracking.controllers.cec import CecController
from tracking.controllers.gpi.options import GPIOptions
from tracking.controllers.gpi.problem import Problem
from tracking.experiments.run import run
from tracking.plants.kinematic import KinematicSimulator
from tracking.problem.dynamics import error_state, stage_cost, terminal_cost
from tracking.problem.scenario import load_scenario

SHORT = {"time.duration": 10.0}  # 20 steps


def cec_run(heading: str):
    sc = load_scenario("lissajous", {**SHORT, "cost.heading": heading})
    return run(sc, KinematicSimulator(sc, noise=False), CecController(), seed=0)


def test_cec_plans_with_the_heading_form_of_the_scenario():
    report, wrapped = cec_run("report"), cec_run("wrapped")
    assert report.solver_failures == 0 and wrapped.solver_failures == 0
    # the start heading is the reference's; the two costs weigh the heading errors that
    # follow differently, so the controls differ
    assert np.abs(report.controls - wrapped.controls).max() > 1e-3


def test_metrics_cost_uses_the_heading_form():
    res = cec_run("wrapped")
    c = res.scenario.cost
    K = len(res.controls)
    e = error_state(res.states[:K], res.refs[:K])
    expected = np.sum(c.gamma ** np.arange(K)
                      * stage_cost(e, res.controls, c.Q_matrix, c.q, c.R_matrix, "wrapped"))
    report_form = np.sum(c.gamma ** np.arange(K)
                         * stage_cost(e, res.controls, c.Q_matrix, c.q, c.R_matrix, "report"))
    assert math.isclose(res.metrics["cost"], expected, rel_tol=1e-12)
    assert not math.isclose(res.metrics["cost"], report_form, rel_tol=1e-6)


def test_gpi_problem_stage_cost_follows_the_heading_form():
    opts = GPIOptions(n_xy=5, xy_half_width=1.0, xy_center_spacing=0.3, n_theta=6,
                      theta_center_spacing=0.8, n_v=2, n_w=3, cache=False)
    costs = {}
    for heading in ("report", "wrapped"):
        sc = load_scenario("circle", {"cost.heading": heading})
        problem = Problem(sc, opts)
        g = problem.grid
        E = np.stack(np.meshgrid(g.x, g.y, g.theta, indexing="ij"), axis=-1)
        np.testing.assert_allclose(problem.tracking_cost,
                                   terminal_cost(E, sc.cost.Q_matrix, sc.cost.q, heading))
        costs[heading] = problem.tracking_cost
    assert np.abs(costs["report"] - costs["wrapped"]).max() > 1.0
