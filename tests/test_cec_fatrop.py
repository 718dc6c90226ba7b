"""FATROP on CEC's stage-ordered NLP (tracking/controllers/cec/stagewise.py), the default
solve on both plants: the stage order
is the same NLP (cost, constraints and bounds carried across exactly), FATROP's plans
cost what IPOPT's cost on recorded states, the compiled solve (codegen=auto) gives the
interpreted one's iterates, and the controller picks it by default."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from tracking.controllers.cec import CecOptions, CecProblem, CecSolvers, compiled
from tracking.controllers.cec.controller import CecController
from tracking.controllers.cec.options import auto_solver
from tracking.controllers.cec.stagewise import StagewiseNlp
from tracking.core.errors import OptionError
from tracking.plants.actuated import ActuatedUnicycle
from tracking.plants.prediction import EulerModel
from tracking.problem.scenario import load_scenario

MODEL = ActuatedUnicycle(radius=0.033, track=0.13, J_sigma=0.0051, J_delta=0.0049,
                         tau_max=0.645, k_v=0.0925, g_v=0.995, g_w=0.997, g_wv=0.0216)


def _point(pb: CecProblem, rng, band: bool):
    """A random canonical point (controls in the box, slacks >= 0) and parameters."""
    sc = pb.scenario
    U = rng.uniform(sc.robot.u_min, sc.robot.u_max, (pb.T, 2))
    E = rng.normal(0.0, 0.2, (pb.T, 3))
    s = rng.uniform(0, 0.1, pb.ns)
    b = rng.uniform(0, 1, pb.nb) * pb.band_max if band else np.zeros(pb.nb)
    w = np.concatenate([U.ravel(), E.ravel(), s, b])
    ref = sc.reference.window(7, pb.T + 1)
    p = pb.parameters(rng.normal(0, 0.2, 3), ref, rng.uniform(sc.robot.u_min,
                                                                sc.robot.u_max))
    return w, p


@pytest.mark.parametrize("chance_penalty", [1e4, 10.0])  # the band left out, and kept
def test_the_stage_order_is_the_same_nlp(chance_penalty):
    sc = load_scenario("lissajous")
    pb = CecProblem(sc, CecOptions(horizon=4, chance_penalty=chance_penalty), MODEL)
    st = StagewiseNlp(pb, sc)
    assert st.has_band == (chance_penalty < 1e4)
    n = st.structure
    assert sum(n["nx"]) + sum(n["nu"]) == st.nw and n["N"] == pb.T
    assert sum(n["ng"]) + sum(n["nx"][1:]) == st.ng == len(st.equality)
    f = ca.Function("f", [st.w, st.p], [st.f])
    g = ca.Function("g", [st.w, st.p], [st.g])
    rng = np.random.default_rng(3)
    for _ in range(5):
        w, p = _point(pb, rng, st.has_band)
        ws, lx, lg = st.to_stages(w, p, np.arange(pb.nw) + 1.0, np.arange(pb.ng) + 1.0)
        gs = g(ws, p).full().ravel()
        assert float(f(ws, p)) == pytest.approx(pb.objective(w, p), rel=1e-12)
        w2, g2, lx2, lg2 = st.from_stages(ws, gs, lx, lg)
        np.testing.assert_allclose(w2, w, atol=1e-14)
        np.testing.assert_allclose(g2, pb.constraints(w, p), atol=1e-9)
        kept = np.ones(pb.nw, bool)
        kept[pb.nu + pb.ne + pb.ns:] = st.has_band
        np.testing.assert_array_equal(lx2[kept], (np.arange(pb.nw) + 1.0)[kept])
        np.testing.assert_array_equal(lg2, np.arange(pb.ng) + 1.0)
        # the rows added for the copies (and for x_0) hold at a carried point
        added = np.ones(st.ng, bool)
        added[st._g_back] = False
        assert np.all(np.asarray(st.equality)[added])
        np.testing.assert_allclose(gs[added], 0.0, atol=1e-12)
        lo, hi = st.lbx[st._w_back[kept]], st.ubx[st._w_back[kept]]
        np.testing.assert_array_equal(lo, pb.lbx[kept])
        np.testing.assert_array_equal(hi, pb.ubx[kept])


def _warm_calls(record, options: CecOptions, steps: int = 25, scenario=None):
    """Solver inputs of a noisy closed loop (CEC planning with the identified model
    through IPOPT): (w0, p, lam_x0, lam_g0) of each warm call (not IPOPT's first, cold)."""
    scenario = load_scenario("lissajous") if scenario is None else scenario
    ctrl = CecController(dataclasses.replace(options, solver="ipopt", codegen="off"))
    calls = record(ctrl, scenario, MODEL, steps, 1)
    return scenario, [c[:4] for c in calls if not c[4]][1:]


def test_fatrop_plans_cost_what_ipopt_plans_cost_on_recorded_states(record_solver_inputs):
    options = CecOptions(horizon=6, codegen="off")
    scenario, calls = _warm_calls(record_solver_inputs, options)
    fat = CecSolvers(CecProblem(scenario, dataclasses.replace(options, solver="fatrop"),
                                MODEL))
    ipo = CecSolvers(CecProblem(scenario, dataclasses.replace(options, solver="ipopt"),
                                MODEL))
    assert fat.solver_name == "fatrop" and fat.stagewise is not None
    pb, gaps = fat.problem, []
    for w0, p, lx, lg in calls:
        w, g, _, _ = fat.call(w0, p, lx, lg)
        assert fat.stats()["return_status"] == "Solve_Succeeded"
        assert pb.violation(w, g) <= 1e-6
        w_ref = ipo.call(w0, p, lx, lg)[0]
        f, f_ref = pb.objective(w, p), pb.objective(w_ref, p)
        gaps.append((f - f_ref) / (abs(f_ref) + 1.0))
    # FATROP stops ~4e-4 above IPOPT's cost on these states (costs ~0.3-800; IPOPT from
    # FATROP's point goes on to its own, measured): within 0.1 % of |f| + 1.
    assert len(gaps) >= 20
    assert max(gaps) <= 1e-3 and min(gaps) >= -1e-3


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(compiled.COMPILER_ENV, raising=False)
    monkeypatch.delenv(compiled.SWITCH_ENV, raising=False)
    if compiled.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    return tmp_path


def test_compiled_fatrop_gives_the_interpreted_iterates_and_auto_compiles_only_it(
        cache, record_solver_inputs):
    # codegen=auto: FATROP compiled, its IPOPT rescue not
    options = CecOptions(horizon=2, solver="fatrop")
    scenario, calls = _warm_calls(record_solver_inputs, options, steps=10)
    fast = CecSolvers(CecProblem(scenario, options, MODEL))
    slow = CecSolvers(CecProblem(scenario, dataclasses.replace(options, codegen="off"),
                                 MODEL))
    assert fast.solver_name == "fatrop" and fast.compiled and not slow.compiled
    _ = fast.rescue_solver
    assert [p.name.split("_")[1] for p in cache.glob("*.so")] == ["fatrop"]
    for w0, p, lx, lg in calls:
        a, b = fast.call(w0, p, lx, lg), slow.call(w0, p, lx, lg)
        assert fast.stats()["return_status"] == slow.stats()["return_status"]
        np.testing.assert_allclose(a[0], b[0], atol=1e-8)
    sqp = CecSolvers(CecProblem(scenario, dataclasses.replace(options, solver="sqp"),
                                EulerModel()))
    assert sqp.solver_name == "sqp" and not sqp.compiled


def test_scenarios_of_one_shape_share_a_compiled_library_and_keep_their_numbers(
        cache, record_solver_inputs):
    """The scenario's numbers (dt, costs, walls, pads) are parameters of the compiled NLP:
    another scenario of the same shape loads the same library, and its solves are its
    own (the interpreted NLP, those numbers folded in as constants, agrees)."""
    options = CecOptions(horizon=2, solver="fatrop")
    first = CecSolvers(CecProblem(load_scenario("lissajous"), options, MODEL))
    other = load_scenario("lissajous", {"time.dt": 0.4, "cost.q": 3.0, "cost.Q": 4.0,
                                        "robot.radius": 0.12,
                                        "arena.bounds": [-2.5, 2.5, -2.2, 2.2]})
    fast = CecSolvers(CecProblem(other, options, MODEL))
    assert first.compiled and fast.compiled
    assert fast.libraries["fatrop"] == first.libraries["fatrop"]
    assert len(list(cache.glob("*.so"))) == 1
    slow = CecSolvers(CecProblem(other, dataclasses.replace(options, codegen="off"), MODEL))
    assert not np.allclose(fast.problem.number_values, first.problem.number_values)
    _, calls = _warm_calls(record_solver_inputs, options, steps=8, scenario=other)
    for w0, p, lx, lg in calls:
        a, b = fast.call(w0, p, lx, lg), slow.call(w0, p, lx, lg)
        np.testing.assert_allclose(a[0], b[0], atol=1e-8)
        np.testing.assert_allclose(a[1], slow.problem.constraints(b[0], p), atol=1e-8)


def test_the_default_solver_is_the_real_time_iteration_with_fatrop_near_obstacles_on_mujoco():
    """solver=auto is the real-time iteration on both plants, with FATROP's full solve
    near obstacles on MuJoCo's identified model only (rti_full_near, by plant unless set);
    FATROP where the iteration does not apply (an exact Hessian, no warm start, GPI's
    value as the terminal cost); IPOPT with the Gauss-Newton Hessian; FATROP refuses that
    Hessian."""
    scenario = load_scenario("lissajous")
    for model, near in ((MODEL, "on"), (EulerModel(), "off")):
        for options, solver in ((CecOptions(horizon=4), "rti"),
                                (CecOptions(horizon=4, hessian="exact"), "fatrop"),
                                (CecOptions(horizon=4, warm_start=False), "fatrop"),
                                (CecOptions(horizon=4, hessian="gauss-newton"), "ipopt")):
            ctrl = CecController(options)
            ctrl.reset(scenario, model)
            assert ctrl.info()["solver"] == solver, (model, options)
            assert ctrl.options.rti_full_near == near
        ctrl = CecController(CecOptions(horizon=4, rti_full_near="off"))
        ctrl.reset(scenario, model)
        assert ctrl.options.rti_full_near == "off"
    assert auto_solver(CecOptions(cost_to_go="gpi")) == "fatrop"
    assert auto_solver(CecOptions()) == "rti"
    with pytest.raises(OptionError, match="hessian"):
        CecOptions(solver="fatrop", hessian="gauss-newton")
    with pytest.raises(OptionError, match="rti_full_near"):
        CecOptions(rti_full_near="near")
    with pytest.raises(OptionError, match="rti_near"):
        CecOptions(rti_near=-0.1)


def test_near_an_obstacle_fatrop_solves_the_step_in_place_of_the_iteration_on_mujoco(
        monkeypatch):
    """On MuJoCo the steps whose last plan comes within the clearance (footprint, margin
    and band, plus rti_near) are FATROP's full solves, the others the iteration's: a run of
    the default scenario, which passes both obstacles, has both kinds; with the switch off
    there is none, and a larger rti_near hands FATROP more steps."""
    from tracking.experiments.run import run
    from tracking.plants import make_simulator, plant_scenario

    scenario = plant_scenario("mujoco", load_scenario("lissajous", {"time.duration": 40}))
    original, full_calls = CecSolvers.call, []

    def call(self, w0, p, lam_x0, lam_g0, rescue=False, cold=False, full=False):
        out = original(self, w0, p, lam_x0, lam_g0, rescue, cold, full)
        if full:  # FATROP's solve, not the iteration's
            full_calls.append(self.last_solver is self.cold_solver)
        return out

    monkeypatch.setattr(CecSolvers, "call", call)
    counts = {}
    for extra in ({}, {"rti_full_near": "off"}, {"rti_near": 0.3}):
        ctrl = CecController(CecOptions(**extra))
        full_calls.clear()
        result = run(scenario, make_simulator("mujoco", scenario, noise=True), ctrl, seed=0)
        info = ctrl.info()
        assert info["solver"] == "rti" and result.metrics["collisions"] == 0
        counts[tuple(extra)] = info["full_steps"]
        assert len(full_calls) == info["full_steps"] and all(full_calls)
    assert 0 < counts[()] < scenario.steps / 2
    assert counts[("rti_full_near",)] == 0
    assert counts[("rti_near",)] > counts[()]


def test_fatrop_retries_a_failed_warm_solve_with_its_default_barrier():
    """One iteration a warm solve: each stops at FATROP's limit (named ..._Warm, never
    used) and is solved again from the same start with the default barrier parameter and
    the cold budget, so the run needs no IPOPT rescue and nothing falls back."""
    from tracking.experiments.run import run
    from tracking.plants.kinematic import KinematicSimulator

    scenario = load_scenario("lissajous", {"time.duration": 15})
    ctrl = CecController(CecOptions(max_iter=1, solver="fatrop"))
    result = run(scenario, KinematicSimulator(scenario, noise=True), ctrl, seed=0)
    info = ctrl.info()
    assert info["solver"] == "fatrop"
    assert info["statuses"]["Maximum_Iterations_Exceeded_Warm"] >= scenario.steps - 2
    assert info["retries"] >= scenario.steps - 2 and info["rescues"] == 0
    assert result.metrics["solver_failures"] == 0 and result.metrics["collisions"] == 0


def test_gauss_newton_runs_with_sqp_and_ipopt():
    """The Gauss-Newton Hessian goes to IPOPT as its upper triangle and to SQP whole
    (sqpmethod refused the triangle: "Hessian must be symmetric")."""
    from tracking.experiments.run import run
    from tracking.plants.kinematic import KinematicSimulator

    scenario = load_scenario("lissajous", {"time.duration": 10})
    for solver in ("sqp", "ipopt"):
        ctrl = CecController(CecOptions(horizon=4, solver=solver, hessian="gauss-newton"))
        result = run(scenario, KinematicSimulator(scenario, noise=False), ctrl, seed=0)
        assert ctrl.info()["hessian"] == "gauss-newton" and ctrl.info()["solver"] == solver
        assert result.metrics["solver_failures"] == 0 and ctrl.solving.rescues == 0
        assert result.metrics["tracking_error"] < 40



@pytest.mark.parametrize("solver", ["rti", "fatrop", "sqp"])
def test_the_first_step_is_ipopt_s_cold_solve_whatever_the_solver(monkeypatch, solver):
    """With no history, the first step is IPOPT's cold solve from the standstill guess
    (FATROP's cold solve there, 4x cheaper, chose another way round on 2 of the 30
    held-out scenarios, tracking them 15-22 % worse on every seed), and the steps after
    go on warm with the solver asked for."""
    from tracking.experiments.run import run
    from tracking.plants.kinematic import KinematicSimulator

    scenario = load_scenario("lissajous", {"time.duration": 5})
    original, calls = CecSolvers.call, []

    def call(self, w0, p, lam_x0, lam_g0, rescue=False, cold=False, full=False):
        out = original(self, w0, p, lam_x0, lam_g0, rescue, cold, full)
        calls.append(rescue)
        return out

    monkeypatch.setattr(CecSolvers, "call", call)
    ctrl = CecController(CecOptions(solver=solver))
    result = run(scenario, KinematicSimulator(scenario, noise=True), ctrl, seed=0)
    assert calls[0] and not any(calls[1:]) and len(calls) >= scenario.steps
    assert result.metrics["solver_failures"] == 0 and ctrl.solving.rescues == 0
