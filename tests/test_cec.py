"""The CEC controller: the report's table, tracking ceilings, safety, the failure
fallback, the once-built NLP, option errors and the benchmark commands. Real CasADi
solves (sqpmethod + qrqp, IPOPT) on the real kinematic simulator throughout."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from tracking.controllers import make_controller
from tracking.controllers.cec import CecController, CecOptions
from tracking.controllers.cec_naive import NaiveCecController
from tracking.experiments.run import run
from tracking.interfaces.cli import main
from tracking.plants.kinematic import KinematicSimulator
from tracking.problem.dynamics import error_state
from tracking.problem.scenario import load_scenario

# The report's table, noise off, T = 10: (γ, q, Q, R, printed "final error").
REPORT_TABLE = [
    (1.0, 1.0, 1.0, 1.0, 132.24),
    (0.9, 1.0, 1.0, 1.0, 111.27),
    (0.8, 1.0, 1.0, 1.0, 118.80),
    (0.9, 1.0, 10.0, 1.0, 112.34),
    (0.9, 10.0, 10.0, 1.0, 110.57),
    (0.9, 20.0, 10.0, 1.0, 108.97),
    (0.9, 20.0, 10.0, 10.0, 110.24),
    (0.9, 20.0, 10.0, 5.0, 105.56),
    (0.9, 20.0, 10.0, 2.0, 108.16),
    (0.9, 40.0, 20.0, 2.0, 108.90),
]

# Regression ceilings of the default controller on the default scenario, with the tuned
# defaults (measured: noise off 30.2 / 0.113 m; noise on, seeds 0-2, 44.1-45.7; before
# tuning 48.6 and 57.1-59.3). They guard against regressions; they are not the tuning
# issue's targets (25 noise off, 40 noise on over 20 seeds), which are not reached.
NOISE_OFF_TRACKING_CEILING = 32.0
NOISE_OFF_RMSE_CEILING = 0.12
NOISE_ON_TRACKING_CEILING = 48.0


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("lissajous")


def run_cec(scenario, noise: bool, seed: int = 0, **options):
    controller = CecController(CecOptions(**options))
    result = run(scenario, KinematicSimulator(scenario, noise=noise), controller, seed=seed,
                 record_plans=True)
    return result, controller


def settle(scenario, controller, steps: int):
    """Drive ``controller`` for ``steps`` noise-free steps; the state reached."""
    controller.reset(scenario)
    sim = KinematicSimulator(scenario, noise=False)
    state = sim.reset(0)
    for k in range(steps):
        u = controller.act(k, state)
        state = sim.step(u)
        controller.applied(u)  # as the run loop does
    return state


@pytest.mark.parametrize("gamma,q,Q,R,printed", REPORT_TABLE,
                         ids=[f"g{g}-q{q:g}-Q{Q:g}-R{R:g}" for g, q, Q, R, _ in REPORT_TABLE])
def test_report_table_row_reproduced_within_two_percent(gamma, q, Q, R, printed):
    sc = load_scenario("report", {"cost.gamma": gamma, "cost.q": q, "cost.Q": Q,
                                  "cost.R": R})
    result, controller = run_cec(sc, noise=False, horizon=10, margin=0.0, chance_eps=0.0,
                                 solver="ipopt", max_iter=3000, cost_to_go="euclidean")
    assert controller.solver_failures == 0
    assert abs(result.metrics["seed_error"] / printed - 1.0) <= 0.02, result.metrics


def test_noise_off_tracking_within_ceiling_and_no_collision(scenario):
    result, controller = run_cec(scenario, noise=False)
    m = result.metrics
    assert m["tracking_error"] <= NOISE_OFF_TRACKING_CEILING
    assert m["position_rmse"] <= NOISE_OFF_RMSE_CEILING
    assert m["collisions"] == 0 and m["min_clearance"] > 0.0
    assert m["solver_failures"] == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_on_tracking_within_ceiling_and_no_collision(scenario, seed):
    result, _ = run_cec(scenario, noise=True, seed=seed)
    m = result.metrics
    assert m["tracking_error"] <= NOISE_ON_TRACKING_CEILING
    assert m["collisions"] == 0
    assert m["solver_failures"] == 0
    assert np.all(np.isfinite(result.controls))


def test_obstacle_constraint_keeps_robot_off_the_reference_inside_c1(scenario):
    # The reference passes 0.30 m inside C1; the controller must leave it, by the margin.
    result, _ = run_cec(scenario, noise=False)
    obstacle = np.array(scenario.arena.obstacles[0])
    ref_dist = np.hypot(*(result.refs[:, :2] - obstacle[:2]).T) - obstacle[2]
    robot_dist = np.hypot(*(result.states[:, :2] - obstacle[:2]).T) - obstacle[2]
    assert ref_dist.min() < -0.25
    assert robot_dist.min() >= 0.15 - 1e-6


def test_failed_step_applies_previous_plan_shifted(scenario):
    # A non-finite measurement (a sensor fault) leaves nothing to solve: the step fails.
    controller = CecController()
    settle(scenario, controller, 5)
    planned_next = controller.problem.split(controller.solving.w)[0][1].copy()
    calls = len(controller.solving.iterations)
    u = controller.act(5, np.array([np.nan, 0.0, 0.0]))
    assert controller.solver_failures == 1 and len(controller.solving.iterations) == calls
    np.testing.assert_allclose(u, planned_next)
    plan = controller.plan()
    assert plan.shape == (controller.options.horizon + 1, 2) and np.all(np.isfinite(plan))


def test_failed_sqp_steps_are_rescued_by_ipopt(scenario):
    # One SQP iteration per step makes most SQP solves fail; IPOPT from a cold start
    # then solves each such step, so nothing falls back.
    result, controller = run_cec(scenario, noise=True, seed=0, max_iter=1, rescue=True,
                                 solver="sqp")
    assert controller.solving.rescues > 0
    assert result.metrics["solver_failures"] == 0
    assert result.metrics["collisions"] == 0


def test_failure_before_any_plan_stops_the_robot(scenario):
    controller = CecController()
    controller.reset(scenario)
    u = controller.act(0, np.array([np.nan, np.nan, np.nan]))
    np.testing.assert_array_equal(u, [0.0, 0.0])
    assert controller.solver_failures == 1 and controller.plan() is None


def test_run_with_failing_solver_never_emits_bad_controls(scenario):
    # One SQP iteration per step: most solves fail; the run loop itself rejects any NaN
    # or out-of-range control, so completing the run is part of the check.
    result, controller = run_cec(scenario, noise=True, seed=0, max_iter=1, rescue=False,
                                 solver="sqp")
    assert result.metrics["solver_failures"] > 0
    u_min, u_max = scenario.robot.u_min, scenario.robot.u_max
    assert np.all(np.isfinite(result.controls))
    assert np.all(result.controls >= u_min) and np.all(result.controls <= u_max)


def test_soft_constraints_stay_feasible_inside_the_margin_and_the_obstacle(scenario):
    controller = CecController()
    controller.reset(scenario)
    cx, cy, r = scenario.arena.obstacles[0]
    # Facing the obstacle's centre: no control keeps p_1 outside the margin (v >= 0).
    for depth in (0.05, -0.3):  # inside the margin; inside the obstacle itself
        controller.reset(scenario)
        state = np.array([cx + r + depth, cy, math.pi])
        u = controller.act(60, state)
        assert controller.solver_failures == 0
        assert np.all(np.isfinite(u))
        assert controller.problem.split(controller.solving.w)[2].max() > 0.0  # slack in use


def test_plan_gives_predicted_positions_from_the_current_one(scenario):
    result, controller = run_cec(scenario, noise=False)
    T = controller.options.horizon
    for k in (0, 57, 120):
        plan = result.plans[k]
        assert plan.shape == (T + 1, 2) and np.all(np.isfinite(plan))
        np.testing.assert_allclose(plan[0], result.states[k, :2], atol=1e-9)
        np.testing.assert_allclose(plan[1], result.states[k + 1, :2], atol=1e-6)


def test_nlp_is_built_once_per_scenario_and_options(scenario):
    a, b = CecController(), CecController()
    a.reset(scenario)
    first = a.problem
    a.reset(scenario)
    b.reset(scenario)
    assert a.problem is first and b.problem is first
    c = CecController(CecOptions(horizon=12))
    c.reset(scenario)
    assert c.problem is not first and c.problem.T == 12
    other = load_scenario("lissajous", {"cost.q": 3.0})
    a.reset(other)
    assert a.problem is not first


def test_warm_start_cuts_solver_iterations(scenario):
    _, warm = run_cec(scenario, noise=False)
    _, cold = run_cec(scenario, noise=False, warm_start=False)
    assert np.median(warm.solving.iterations) < np.median(cold.solving.iterations)


def test_reference_window_has_unwrapped_headings_like_the_reference(scenario):
    controller = CecController()
    controller.reset(scenario)
    T = controller.options.horizon
    for k in (0, 7, 41, 99, scenario.steps - 1, scenario.steps + 5):
        win = controller.window(k)
        np.testing.assert_allclose(win, scenario.reference.window(k, T + 1), atol=1e-12)
        assert -math.pi <= win[0, 2] < math.pi
        assert np.all(np.abs(np.diff(win[:, 2])) < math.pi)


def test_sqp_and_ipopt_solve_the_same_problem(scenario):
    state = settle(scenario, CecController(), 20)
    us = []
    for solver in ("sqp", "ipopt"):
        controller = CecController(CecOptions(solver=solver, tol=1e-8, max_iter=500,
                                              warm_start=False))
        controller.reset(scenario)
        us.append(controller.act(20, state))
    np.testing.assert_allclose(us[0], us[1], atol=1e-4)


def test_report_method_and_project_cec_agree_on_the_first_control(scenario):
    naive = NaiveCecController()
    naive.reset(scenario)
    fast = CecController(CecOptions(margin=0.0, solver="ipopt", tol=1e-8, max_iter=500))
    fast.reset(scenario)
    start = np.array(scenario.robot.start)
    np.testing.assert_allclose(fast.act(0, start), naive.act(0, start), atol=1e-4)


@pytest.mark.parametrize("setting,words", [
    ("cec.horizon=0", "cec.horizon: must be >= 1"),
    ("cec.margin=-0.1", "cec.margin: must be"),
    ("cec.margin=-2", "or -1 (by plant)"),
    ("cec.solver=magic", "cec.solver: must be one of"),
    ("cec.max_iter=0", "cec.max_iter: must be >= 1"),
    ("cec.slack_penalty=0", "cec.slack_penalty: must be > 0"),
    ("cec.horizon=2.5", "cec.horizon: must be an integer"),
    ("cec.chance_eps=0.7", "cec.chance_eps: must be in [0, 0.5)"),
    ("cec.chance_stages=0", "cec.chance_stages: must be >= 1"),
    ("cec.escape_margin=-0.5", "cec.escape_margin: must be >= 0 [m], or -1"),
    ("cec.rti_full_near=maybe", "cec.rti_full_near: must be one of auto, on, off"),
    ("cec.rti_near=-1", "cec.rti_near: must be a finite number >= 0 [m]"),
])
def test_bad_option_exits_2_with_one_clear_line(capsys, setting, words):
    code = main(["run", "--controller", "cec", "--no-noise", "--set", setting])
    err = capsys.readouterr().err
    assert code == 2
    assert words in err and len(err.strip().splitlines()) == 1


def test_bad_option_through_the_command_line_exits_2():
    proc = subprocess.run([sys.executable, "-m", "tracking", "run", "--controller", "cec",
                           "--set", "cec.horizon=0"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert "cec.horizon: must be >= 1" in proc.stderr and "Traceback" not in proc.stderr


def test_cec_options_reach_the_controller_through_the_registry():
    controller = make_controller("cec", {"horizon": 7, "margin": 0.2, "solver": "ipopt"})
    assert isinstance(controller, CecController)
    assert (controller.options.horizon, controller.options.margin,
            controller.options.solver) == (7, 0.2, "ipopt")


def test_the_default_margin_is_by_plant_and_a_given_one_is_kept():
    """cec.margin = -1: 0.15 m planning with the report's step, 0.10 m with the MuJoCo
    plant's identified model (whose footprint every pad has already), 0.15 m again under a
    safety filter (whose set keeps more room than a 0.10 m plan); the NLP's first stage
    keeps footprint + margin from each obstacle, and the result file says which."""
    from tracking.controllers.cec.options import MARGIN_STEPPED, MARGIN_SWEPT
    from tracking.controllers.safety import wrap_safety
    from tracking.plants import make_simulator, plant_scenario

    assert (MARGIN_STEPPED, MARGIN_SWEPT) == (0.15, 0.10)
    sc = load_scenario("lissajous")
    mj = plant_scenario("mujoco", sc)
    model = make_simulator("mujoco", mj, noise=False).prediction_model()
    for scenario, plant_model, want in ((sc, None, 0.15), (mj, model, 0.10)):
        ctrl = make_controller("cec", {"codegen": "off"})
        ctrl.reset(scenario, plant_model)
        assert ctrl.given_options.margin == -1
        assert ctrl.options.margin == pytest.approx(want)
        assert ctrl.problem.policy.stage_pad(1) == pytest.approx(scenario.robot.radius + want)
        assert ctrl.info()["margin"] == pytest.approx(want)
    given = make_controller("cec", {"margin": 0.2, "codegen": "off"})
    given.reset(mj, model)
    assert given.options.margin == 0.2 and given.info()["margin"] == 0.2
    inner = make_controller("cec", {"codegen": "off"})
    wrapped = wrap_safety(inner, {"filter": True})
    assert wrapped.inner is inner and inner.filtered
    inner.reset(mj, model)  # as the filter's reset does, without computing its set here
    assert inner.options.margin == pytest.approx(0.15)
    assert inner.problem.policy.stage_pad(1) == pytest.approx(mj.robot.radius + 0.15)
    with pytest.raises(ValueError, match="by plant"):  # an unresolved -1 never reaches a pad
        from tracking.controllers.clearance import ClearancePolicy
        ClearancePolicy.from_options(sc, cec=CecOptions())


def test_bench_cec_writes_both_timings_and_their_ratio(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code = main(["bench", "cec", "--set", "time.duration=5", "--json", str(out)])
    assert code == 0
    data = json.loads(out.read_text())
    assert data["steps"] == 10
    assert data["naive_ms"] > 0 and data["fast_ms"] > 0
    assert data["ratio"] == pytest.approx(data["naive_ms"] / data["fast_ms"])
    assert data["naive"]["finite_controls"] and data["fast"]["finite_controls"]
    assert "ratio (median)" in capsys.readouterr().out
    assert main(["bench", "cec", "--set", "time.duration=5", "--json", str(out)]) == 2


def test_bench_cec_quality_reports_noise_off_and_seeds(tmp_path):
    out = tmp_path / "quality.json"
    code = main(["bench", "cec-quality", "--set", "time.duration=10", "--seeds", "2",
                 "--json", str(out)])
    assert code == 0
    data = json.loads(out.read_text())
    assert data["noise_on"]["seeds"] == [0, 1]
    assert len(data["noise_on"]["tracking_error"]) == 2
    assert data["noise_on"]["nan_controls"] == 0
    assert data["noise_off"]["collisions"] == 0


def test_horizon_is_bounded_with_a_clear_error(cli):
    from tracking.controllers.cec import MAX_HORIZON, CecOptions

    code, _, err = cli("run", "--controller", "cec", "--set", "cec.horizon=100")
    assert code == 2 and err.count("\n") == 1
    assert f"cec.horizon: must be <= {MAX_HORIZON} steps" in err and "got 100" in err
    assert CecOptions(horizon=MAX_HORIZON).horizon == MAX_HORIZON


PARKED = """
name = "parked"
[time]
duration = 60.0
[robot]
start = [-0.62, 0.0, 0.0]
[reference]
kind = "circle"
radius = 0.55
speed = 0.1
[arena]
obstacles = [[0.0, 0.0, 0.5]]
[cost]
R = 1.0
heading = "report"
"""


def _longest_park(result, pad: float) -> int:
    """The longest run of steps standing still (v < 0.02) inside the margin."""
    clear = result.scenario.arena.clearance(result.states[:-1, :2], pad)
    parked = (result.controls[:, 0] < 0.02) & (clear < 0.0)
    best = run_len = 0
    for p in parked:
        run_len = run_len + 1 if p else 0
        best = max(best, run_len)
    return best


def test_cec_escapes_when_parked_inside_its_margin_under_noise(write_scenario):
    """Started 0.12 m from an obstacle it faces (inside the 0.15 m margin), tracking a slow
    circle that runs 0.05 m outside the obstacle: the standstill inside the margin that
    noise walks into the obstacle. With the NLP's obstacles as constants, the plan parked
    for up to 10 steps without the escape and collided on 15 steps over seeds 0-4
    (measured); with them as slot parameters (``max_obstacles``) the parks are at most 4
    steps and 3 collision steps without the escape, 2 with it (measured). This checks the
    escape's outcome: short parks and rare contacts. The margin is not noise-proof: a robot
    tracking this close can still be pushed in by a single 3σ draw. Measured with the
    report's cost and no chance tightening, where the blind spot was found."""
    sc = load_scenario(write_scenario(PARKED))
    sim = KinematicSimulator(sc, noise=True)
    pad = sc.robot.radius + CecOptions().for_plant().margin  # the report's plant: 0.15
    ctrl = make_controller("cec", {"escape": True, "chance_eps": 0.0})
    results = [run(sc, sim, ctrl, seed=s) for s in range(5)]
    assert max(_longest_park(r, pad) for r in results) <= 4
    assert sum(r.metrics["collisions"] for r in results) <= 3
    assert sum(r.metrics["collisions"] > 0 for r in results) <= 2


def test_rescue_solver_is_built_in_reset_not_in_a_timed_step():
    """The IPOPT rescue is built when the controller is reset, so the first step that
    needs it does not pay for building it (one step took 1.4 s when it was built there)."""
    sc = load_scenario("lissajous", {"time.duration": 5.0, "robot.start": [1.4, 0.1, 1.6]})
    ctrl = CecController(CecOptions(horizon=7))  # a problem no other test has built
    ctrl.reset(sc)
    assert ctrl.solvers._rescue is not None
    assert CecController(CecOptions(horizon=7, rescue=False)).options.rescue is False


def test_a_guess_gets_the_least_slacks_that_satisfy_every_constraint():
    """An escape guess is a plan of the NLP itself: the model's rollout, with each stage's
    slack the least that satisfies all of that stage's constraints (swept-path points
    included). Evaluated through the NLP's own constraint function."""
    sc = load_scenario("lissajous", {"robot.start": [1.0, 1.3, 1.5708]})  # facing C2
    ctrl = CecController(CecOptions(path_points=2))
    ctrl.reset(sc)
    pb = ctrl.problem
    state = np.array(sc.robot.start)
    ref = ctrl.window(0)
    e0 = error_state(state, ref[0])
    p = ctrl.problem.parameters(e0, ref, np.zeros(2))
    U = np.tile([sc.robot.v_range[1], 0.0], (pb.T, 1))
    w = ctrl.solving.guess(e0, ref, p, ctrl.u_prev, U)
    g = pb.constraints(w, p)
    assert pb.violation(w, g) < 1e-9
    s = pb.split(w)[2]
    assert s.max() > 0.05  # the guess drives through constraints: slacks are needed
    for i in np.flatnonzero(s > 0):  # and none is larger than it must be
        w2 = w.copy()
        w2[pb.nu + pb.ne + i] -= 1e-6
        assert pb.violation(w2, pb.constraints(w2, p)) > 0


def test_cec_on_mujoco_escapes_beside_the_obstacle_its_circle_runs_through():
    """Regression scenario gen-11-006, MuJoCo, seed 0: the circle runs through an obstacle
    of 0.48 m, and CEC parks beside it turning on the spot. Its escape plans were cheaper
    by half, but IPOPT stopped at its iteration limit from every one of them, so they were
    dropped, and the noise walked the robot into the obstacle (13 collision steps,
    `tracking_error` 132, measured). The guess itself is now kept when it is cheaper."""
    from tracking.plants import make_simulator, plant_scenario

    sc = plant_scenario("mujoco", load_scenario("tracking/scenarios/generated/gen-11-006.toml"))
    sim = make_simulator("mujoco", sc, noise=True)
    ctrl = make_controller("cec", {})
    r = run(sc, sim, ctrl, seed=0)
    assert r.metrics["collisions"] == 0
    assert r.controller_info["escapes"] >= 1
    assert r.metrics["tracking_error"] < 100


def _nlp_stage_pads(ctrl) -> np.ndarray:
    """The clearance from the robot's centre that the built NLP asks of each constrained
    stage, read from its own constraint rows: obstacle 0's row at stage t is
    ‖p_t − c‖ − (r + pad_t) + s_t, evaluated at a plan with zero slacks."""
    pb, sc = ctrl.problem, ctrl.scenario
    ref = ctrl.window(0)
    e0 = error_state(np.array(sc.robot.start), ref[0])
    p = ctrl.problem.parameters(e0, ref, ctrl.u_prev)
    w = ctrl.solving.guess(e0, ref, p, ctrl.u_prev)
    w[pb.nu + pb.ne:] = 0.0
    rows = pb.constraints(w, p)[pb.n_dyn:].reshape(-1, pb.n_per_stage)
    cx, cy, r = sc.arena.obstacles[0]
    pos = pb.positions(w, ref, e0)[pb.stages]
    return np.hypot(pos[:, 0] - cx, pos[:, 1] - cy) - r - rows[:, 4]


def test_the_nlp_tightens_each_stage_by_the_chance_constraint_until_its_last_stage():
    """The NLP's own constraint rows: stage t keeps radius + margin + z·σ·(√min(t, S) − 1),
    nothing extra at stage 1 (the margin covers one step's noise), then growing with σ and
    with 1 − ε, constant after S; no tightening with ε = 0."""
    sc = load_scenario("lissajous")
    z = 3.090232  # the normal quantile of 1 - 1e-3
    grow = np.sqrt(np.minimum(np.arange(1, 10), 3)) - 1.0  # stages 1..9 of T = 10
    base = sc.robot.radius + 0.15

    def pads(scenario, **options):
        ctrl = CecController(CecOptions(**options))
        ctrl.reset(scenario)
        assert ctrl.problem.stages == list(range(1, 10))
        return _nlp_stage_pads(ctrl)

    tight = pads(sc, chance_eps=1e-3, chance_stages=3)
    np.testing.assert_allclose(tight, base + z * 0.04 * grow, atol=1e-9)
    assert tight[2] - tight[0] == pytest.approx(0.0905, abs=1e-4)
    noisier = load_scenario("lissajous", {"noise.sigma": [0.08, 0.08, 0.004]})
    # C1 is 0.5 m from two walls: a pad of 0.25 m or more would close those passages, so
    # there it keeps the footprint and half of its half of the gap, 0.125 m.
    wanted = base + 2 * z * 0.04 * grow
    wanted = np.where(wanted >= 0.25, sc.robot.radius + 0.5 * (0.25 - sc.robot.radius), wanted)
    assert wanted[0] == pytest.approx(0.15) and wanted[-1] == pytest.approx(0.125)
    np.testing.assert_allclose(pads(noisier, chance_eps=1e-3, chance_stages=3), wanted,
                               atol=1e-9)
    looser = pads(sc, chance_eps=1e-2, chance_stages=3) - base
    assert 0 < looser[2] < tight[2] - base
    five = base + z * 0.04 * (np.sqrt(np.minimum(np.arange(1, 10), 5)) - 1.0)
    five = np.where(five >= 0.25, 0.125, five)  # as above: C1's passages stay open
    assert five[-1] == pytest.approx(0.125)
    np.testing.assert_allclose(pads(sc, chance_eps=1e-3, chance_stages=5), five, atol=1e-9)
    np.testing.assert_allclose(pads(sc, chance_eps=0.0), base, atol=1e-9)


def test_a_first_step_into_an_obstacle_is_never_applied_while_standing_still_is_safe():
    """Regression scenario gen-11-011, seed 4 (kinematic): an early stop with a large
    first-stage slack was accepted as feasible and drove the robot 0.12 m into the obstacle
    (measured). Now such a plan is solved again, and if it still runs in, the robot stops
    (turning as planned). Checked at every step of the run: no applied control's Euler
    step ends inside an obstacle or a wall from a clear pose, and no collision."""
    sc = load_scenario("tracking/scenarios/generated/gen-11-011.toml")
    r = run(sc, KinematicSimulator(sc, noise=True), make_controller("cec", {}), seed=4)
    assert r.metrics["collisions"] == 0
    from tracking.problem.dynamics import unicycle_step
    for k in range(r.steps):
        x = r.states[k]
        if sc.arena.clearance(x[:2], sc.robot.radius) >= 0:
            nxt = unicycle_step(x, r.controls[k], sc.dt)
            assert sc.arena.clearance(nxt[:2], sc.robot.radius) >= 0, k
    assert {"vetoes", "stops"} <= set(r.controller_info)


def test_a_standstill_short_of_the_tightened_margin_counts_as_parked():
    """With the chance tightening a plan that waits beside an obstacle violates its later
    stages' margins; the escape treats a standstill within the largest of them as parked
    (regression scenarios gen-11-003 and 004: 3 runs with a collision in 150 -> 0,
    measured), unless ``escape_margin`` says otherwise. The band is the NLP's own: its
    largest stage clearance, read from the constraint rows."""
    sc = load_scenario("lissajous")
    auto = CecController(CecOptions())
    auto.reset(sc)
    pads = _nlp_stage_pads(auto)
    assert pads.max() - pads.min() == pytest.approx(0.0905, abs=1e-4)  # z·σ·(√3 − 1)
    assert auto.recovery.parked_pad == pytest.approx(pads.max(), abs=1e-9)
    fixed = CecController(CecOptions(escape_margin=0.0))
    fixed.reset(sc)
    assert fixed.recovery.parked_pad == pytest.approx(sc.robot.radius + 0.15)
    # standing still 0.2 m from C2 (inside margin + tightening, outside the margin alone)
    state = np.array([1.0, 2.0 - 0.5 - 0.2, math.pi / 2])
    w = np.zeros(auto.problem.nw)
    assert auto.recovery.parked(w, state) and not fixed.recovery.parked(w, state)


def test_the_wall_escape_turns_into_the_arena():
    """Bug: the "away" headings of the walls were reversed (π for xmin). 5 cm off xmin,
    facing +x, both "away" guesses turned round and drove to x = -4.35, beyond the wall at
    -3. Each must end inside the arena, farther from the wall than it started; for every
    wall."""
    sc = load_scenario("lissajous", {"arena.obstacles": []})
    ctrl = CecController()
    ctrl.reset(sc)
    xmin, xmax, ymin, ymax = sc.arena.bounds
    d = sc.robot.radius + 0.05
    starts = [([xmin + d, 0.0, 0.0], 0), ([xmax - d, 0.0, 0.0], 1),
              ([0.0, ymin + d, 0.0], 2), ([0.0, ymax - d, math.pi / 2], 3)]
    for start, wall in starts:
        state = np.array(start)
        for U in ctrl.recovery.escape_guesses(state)[:2]:  # the two "away" guesses
            x = state
            for u in U:
                x = ctrl.model.step(x, u, np.zeros(2), sc.dt)
            clear = sc.arena.clearances(x[:2], sc.robot.radius)
            assert clear.min() > 0, (start, x)
            assert clear[wall] > 0.05 + 0.4, (start, x)  # farther from its wall


def test_walls_keep_the_swept_path_inside_by_the_margin():
    """Bug: obstacles were padded for the swept path's bulge past its chord, walls were
    not. A plan turning along the xmax wall whose stages keep the margin had its arcs
    0.03 m beyond it with no slack. Now every step's path (the model's, 32 points) keeps
    the margin from the walls, give or take the slacks of the stages at its ends."""
    from tracking.plants.prediction import ArcModel

    sc = load_scenario("lissajous")
    model = ArcModel()
    ctrl = CecController(CecOptions(path_points=1, chance_eps=0.0))
    ctrl.reset(sc, model)
    pb = ctrl.problem
    assert pb.chord_pad > 0.03
    xmax = sc.arena.bounds[1]
    pad = sc.robot.radius + 0.15
    a = 0.5 * sc.robot.w_range[1] * sc.dt  # half a step's turn: the arc's peak mid-step
    state = np.array([xmax - pad - 0.01, 0.0, math.pi / 2 - a])  # turning left along xmax
    U = np.tile([sc.robot.v_range[1], sc.robot.w_range[1]], (pb.T, 1))
    ref = ctrl.window(0)
    e0 = error_state(state, ref[0])
    p = ctrl.problem.parameters(e0, ref, ctrl.u_prev)
    w = ctrl.solving.guess(e0, ref, p, ctrl.u_prev, U)  # least slacks for the NLP
    slack = np.concatenate([[0.0], pb.split(w)[2]])  # stage 0: the measured pose
    assert sc.arena.clearance(state[:2], pad) > 0
    x, prev = state, ctrl.u_prev
    for t in pb.stages:
        path = np.array(model.path(x, U[t - 1], prev, sc.dt, 32))
        walls = sc.arena.clearances(path[:, :2], pad)[:, len(sc.arena.obstacles):]
        assert walls.min() >= -max(slack[t - 1], slack[t]) - 1e-9, t
        x, prev = path[-1], U[t - 1]


def test_cec_predicts_from_the_command_the_loop_applied():
    """The previous command is the loop's (``applied``), not the controller's own last
    output: when a filter replaced it, the NLP's first predicted step starts from the
    replaced command. A plant model with an actuator lag makes the difference visible."""
    from tracking.plants.prediction import PlantModel
    from tracking.problem.dynamics import unicycle_step

    class Lagged(PlantModel):
        """The Euler step under the mean of the command and the previous one."""

        name = "lagged"
        uses_previous_command = True

        def step(self, x, u, u_prev, dt):
            return unicycle_step(x, 0.5 * (u + u_prev), dt)

        def path(self, x, u, u_prev, dt, n):
            return [unicycle_step(x, 0.5 * (u + u_prev), dt * (i + 1) / n) for i in range(n)]

    sc = load_scenario("lissajous")
    ctrl = CecController()
    ctrl.reset(sc, Lagged())
    state = np.array(sc.robot.start)
    u0 = ctrl.act(0, state)
    other = np.array([0.0, -1.0])  # what a safety filter applied instead
    assert np.abs(u0 - other).max() > 0.3
    ctrl.applied(other)
    state = Lagged().step(state, other, np.zeros(2), sc.dt)
    u1 = ctrl.act(1, state)
    plan = ctrl.plan()
    np.testing.assert_allclose(plan[1], Lagged().step(state, u1, other, sc.dt)[:2], atol=1e-6)
    assert np.abs(plan[1] - Lagged().step(state, u1, u0, sc.dt)[:2]).max() > 1e-3


def test_with_the_real_time_iteration_the_escape_iterates_from_its_guesses(write_scenario,
                                                                           monkeypatch):
    """Where the real-time iteration is the solver (the kinematic plant's default), the
    escape solves from each guess with the iteration's QPs, not FATROP's cold solve: no
    cold call but the failed iterations' retries. At 100 small obstacles that took the
    kinematic p99 from 18.4 to 6.2 ms, the same RMSE (measured)."""
    sc = load_scenario(write_scenario(PARKED))
    ctrl = make_controller("cec", {"escape": True, "chance_eps": 0.0})
    ctrl.reset(sc)
    solvers, calls = ctrl.solvers, []
    original = solvers.call

    def call(w0, p, lam_x0, lam_g0, rescue=False, cold=False, full=False):
        calls.append(cold)
        return original(w0, p, lam_x0, lam_g0, rescue, cold, full)

    monkeypatch.setattr(solvers, "call", call)
    sim = KinematicSimulator(sc, noise=True)
    escapes = retries = 0
    for seed in range(5):
        run(sc, sim, ctrl, seed=seed)
        info = ctrl.info()
        assert ctrl.solvers is solvers and info["solver"] == "rti"
        escapes += info["escapes"]
        retries += info["retries"]
    assert escapes >= 1
    assert sum(calls) == retries
