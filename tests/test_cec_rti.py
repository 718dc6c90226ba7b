"""CEC's real-time iteration (tracking/controllers/cec/rti.py, ``cec.solver=rti``): the
condensed NLP is CecProblem's (its rollout satisfies the dynamics, its constraints are the
same rows), iterated it reaches FATROP's plans on recorded states, the compiled iteration
(DAQP's C linked in) gives the interpreted one's iterates, a failed iteration is retried by
FATROP's full solve, and closed loop it tracks as FATROP does on both plants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tracking.controllers.cec import CecOptions, CecProblem, CecSolvers, compiled
from tracking.controllers.cec.controller import CecController
from tracking.controllers.cec.rti import RealTimeIteration
from tracking.core.errors import OptionError
from tracking.experiments.run import run
from tracking.plants import make_simulator, plant_scenario
from tracking.plants.actuated import ActuatedUnicycle
from tracking.plants.prediction import EulerModel
from tracking.problem.scenario import load_scenario

MODEL = ActuatedUnicycle(radius=0.033, track=0.13, J_sigma=0.0051, J_delta=0.0049,
                         tau_max=0.645, k_v=0.0925, g_v=0.995, g_w=0.997, g_wv=0.0216)


def _warm_calls(record, options: CecOptions, steps: int = 20):
    """Solver inputs of a noisy closed loop (CEC planning with the identified model through
    FATROP): (w0, p) of each warm call."""
    scenario = load_scenario("lissajous")
    ctrl = CecController(dataclasses.replace(options, solver="fatrop"))
    calls = record(ctrl, scenario, MODEL, steps, 1)
    return scenario, [c[:2] for c in calls if not c[4]][1:]


def test_the_condensed_nlp_is_the_problems_own(record_solver_inputs):
    """After a single QP, stopped short of convergence, the plan returned is feasible for
    CecProblem's NLP: its rollout satisfies the dynamics rows, its slacks are the least
    that satisfy every position row (the QP's satisfy the linearized rows only), its merit
    is the NLP's cost there, and it is an early stop, counted as inexact."""
    options = CecOptions(horizon=5, rti_iterations=1)
    scenario, calls = _warm_calls(record_solver_inputs, options, steps=8)
    pb = CecProblem(scenario, options, MODEL)
    rti = RealTimeIteration(pb, max_qps=1, line_search=True)
    for w0, p in calls:
        w = rti.solve(w0, p)
        assert w is not None and rti.status == "Maximum_Iterations_Exceeded"
        g = pb.constraints(w, p)
        np.testing.assert_allclose(g[:pb.n_dyn], 0.0, atol=1e-12)
        assert pb.violation(w, g) <= 1e-12  # every row and bound
        i = pb.nu + pb.ne  # the slacks: each stage's least, given its band
        no_slack = w.copy()
        no_slack[i:i + pb.ns] = 0.0
        rows = pb.constraints(no_slack, p)[pb.n_dyn:].reshape(-1, pb.n_per_stage)
        np.testing.assert_allclose(w[i:i + pb.ns], np.maximum(0.0, -rows.min(axis=1)),
                                   atol=1e-12)
        assert rti._rolled(rti.to_z(w), p)[-1] == pytest.approx(pb.objective(w, p),
                                                                rel=1e-9)


@pytest.mark.parametrize("line_search", [False, True])
def test_iterated_it_reaches_fatrops_plans_on_recorded_states(record_solver_inputs,
                                                              line_search):
    options = CecOptions(horizon=6)
    scenario, calls = _warm_calls(record_solver_inputs, options)
    fat = CecSolvers(CecProblem(scenario, dataclasses.replace(options, solver="fatrop"),
                                MODEL))
    pb = fat.problem
    rti = RealTimeIteration(pb, max_qps=100, step_tol=1e-6, line_search=line_search)
    gaps, converged = [], 0
    for w0, p in calls:
        w = rti.solve(w0, p)
        assert w is not None
        converged += rti.status == "Solve_Succeeded"
        w_ref, g_ref, _, _ = fat.call(w0, p, np.zeros(pb.nw), np.zeros(pb.ng))
        assert fat.stats()["return_status"] == "Solve_Succeeded"
        # the iterate is feasible for the NLP (its own slacks cover any violation)
        assert pb.violation(w, pb.constraints(w, p)) <= 1e-6
        f, f_ref = pb.objective(w, p), pb.objective(w_ref, p)
        gaps.append((f - f_ref) / (abs(f_ref) + 1.0))
        if line_search:
            np.testing.assert_allclose(w[:pb.nu], w_ref[:pb.nu], atol=2e-3)
    assert len(gaps) >= 15
    # the same local optimum: within 0.1 % of |f| + 1 either way (FATROP, an interior
    # point method, ends with slacks ~1e-8 below their bound of 0: -5e-4 of cost)
    assert max(gaps) <= 1e-3 and min(gaps) >= -1e-3
    # Full steps: on a state far from the reference (cost 344) the iterates keep moving by
    # 0.1-0.4 around FATROP's plan, at its cost (measured); the others converge (linearly,
    # Gauss-Newton). The merit's step choice converges on every state, to FATROP's plan.
    assert converged >= (1.0 if line_search else 0.9) * len(calls)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(compiled.COMPILER_ENV, raising=False)
    monkeypatch.delenv(compiled.SWITCH_ENV, raising=False)
    if compiled.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    return tmp_path


def test_compiled_and_interpreted_iterations_agree(cache, record_solver_inputs, monkeypatch):
    options = CecOptions(horizon=3)
    scenario, calls = _warm_calls(record_solver_inputs, options, steps=10)
    pb = CecProblem(scenario, options, MODEL)
    fast = RealTimeIteration(pb, max_qps=3)
    assert fast.compiled and list(cache.glob("tracking/cec/cec_rti_step_*.so"))
    monkeypatch.setenv(compiled.SWITCH_ENV, "off")
    slow = RealTimeIteration(pb, max_qps=3)
    assert not slow.compiled
    for w0, p in calls:
        w_fast, w_slow = fast.solve(w0, p), slow.solve(w0, p)
        assert fast.qps == slow.qps and fast.status == slow.status
        np.testing.assert_allclose(w_fast, w_slow, rtol=1e-9, atol=1e-9)


def test_a_failed_iteration_is_retried_by_fatrops_full_solve(record_solver_inputs):
    """A start the QP cannot use (not finite) fails the iteration; the step is then
    FATROP's from the shifted solution, counted as a retry."""
    options = CecOptions(horizon=4, solver="rti")
    scenario = load_scenario("lissajous")
    ctrl = CecController(options)
    record_solver_inputs(ctrl, scenario, MODEL, 3, 0)
    solving = ctrl.solving
    assert solving.solvers.rti is not None and solving.w is not None
    w0 = solving.shifted_controls()
    w0[0] = np.nan
    assert solving.attempt(w0, None, None, p=solving.problem.parameters(
        np.zeros(3), ctrl.window(3), np.zeros(2))) is None
    assert solving.statuses.get("rti_qp_failed") == 1
    # in a step: the RTI's start poisoned (a failure injected), FATROP's full solve from
    # the shifted solution takes the step
    start = solving.shifted_controls

    def poisoned():
        w = start()
        w[0] = np.nan
        return w

    solving.shifted_controls = poisoned
    retries = solving.retries
    state = np.array(scenario.reference.sample(np.array([3]))[0])
    u = ctrl.act(3, state)
    assert np.all(np.isfinite(u)) and ctrl.solver_failures == 0
    assert solving.retries == retries + 1
    assert solving.statuses["rti_qp_failed"] == 2


@pytest.mark.parametrize("sim", ["kinematic", "mujoco"])
def test_closed_loop_it_tracks_as_fatrop_does(sim):
    """Noise off, the default scenario's first 30 s: the real-time iteration's tracking
    error (3 QPs a step at most) within 3 % of FATROP's full solve, no collision, no
    failed step."""
    scenario = plant_scenario(sim, load_scenario("lissajous",
                                                 overrides={"time.duration": 30.0}))
    errors = {}
    for solver in ("fatrop", "rti"):
        simulator = make_simulator(sim, scenario, noise=False)
        ctrl = CecController(CecOptions(solver=solver))
        result = run(scenario, simulator, ctrl, seed=0)
        simulator.close()
        m = result.metrics
        assert m["collisions"] == 0 and m["solver_failures"] == 0
        errors[solver] = m["tracking_error"]
        if solver == "rti":
            info = ctrl.info()
            assert info["solver"] == "rti" and info["retries"] == 0
            assert info["hessian"] == "gauss-newton" and info["compiled"] is False  # suite
            stopped = info["statuses"].get("Maximum_Iterations_Exceeded", 0)
            assert stopped > 0 and info["inexact_solves"] == stopped  # early stops
    assert errors["rti"] <= 1.03 * errors["fatrop"]


def test_it_compiles_into_cecs_cache_as_cec_codegen_says(tmp_path, monkeypatch):
    """``cec.codegen=off`` keeps it interpreted; compiled, its libraries go where CEC's
    others do (``TRACKING_CEC_CACHE``), not under ``XDG_CACHE_HOME``."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path / "cec"))
    monkeypatch.delenv(compiled.COMPILER_ENV, raising=False)
    monkeypatch.delenv(compiled.SWITCH_ENV, raising=False)
    if compiled.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    scenario = load_scenario("lissajous")
    off = CecSolvers(CecProblem(scenario, CecOptions(horizon=3, solver="rti", codegen="off"),
                                EulerModel()))
    assert off.rti is not None and not off.rti.compiled and not off.compiled
    assert not list(tmp_path.rglob("cec_rti_*.so"))
    on = CecSolvers(CecProblem(scenario, CecOptions(horizon=3, solver="rti"), EulerModel()))
    assert on.rti is not None and on.rti.compiled
    assert len(list((tmp_path / "cec").glob("cec_rti_*.so"))) == 2  # iteration, rollout
    assert not list((tmp_path / "xdg").rglob("*.so"))


def test_without_a_compiler_it_runs_interpreted_and_says_so_once(tmp_path, monkeypatch,
                                                                  caplog):
    """No C compiler (``TRACKING_CC`` names none): the iteration and its FATROP fallback
    are built interpreted, nothing is written to the cache, one line says so, and the
    controller runs on them."""
    import logging

    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path / "cec"))
    monkeypatch.setenv(compiled.COMPILER_ENV, "no-such-compiler-xyz")
    monkeypatch.delenv(compiled.SWITCH_ENV, raising=False)
    monkeypatch.setattr(compiled, "_warned", set())
    scenario = load_scenario("lissajous", {"time.duration": 2.0})
    options = CecOptions(horizon=3, solver="rti")
    with caplog.at_level(logging.WARNING, logger="tracking"):
        solvers = CecSolvers(CecProblem(scenario, options, EulerModel()))
        ctrl = CecController(options)
        ctrl.reset(scenario, EulerModel())
        u = ctrl.act(0, np.array(scenario.robot.start))
    assert solvers.rti is not None and not solvers.rti.compiled and not solvers.compiled
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "no-such-compiler-xyz" in warnings[0]
    assert not list(tmp_path.rglob("*.so"))
    assert np.all(np.isfinite(u)) and not ctrl.info()["compiled"]


def test_rti_options_are_checked():
    with pytest.raises(OptionError, match="rti_iterations"):
        CecOptions(solver="rti", rti_iterations=0)
    with pytest.raises(OptionError, match="exact"):
        CecOptions(solver="rti", hessian="exact")
    with pytest.raises(OptionError, match="gpi"):
        CecOptions(solver="rti", cost_to_go="gpi")
    with pytest.raises(OptionError, match="warm_start"):
        CecOptions(solver="rti", warm_start=False)
