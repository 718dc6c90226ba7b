"""The safety filter (tracking/controllers/safety.py): any controller, its control checked on
the plant's model and replaced when unsafe; interventions counted in the result file."""

import json

import numpy as np
import pytest

from tracking.controllers import make_controller
from tracking.controllers.safety import ClearanceCheck, SafetyFilter, SafetyOptions, chord_sag
from tracking.experiments.run import run
from tracking.plants import make_simulator
from tracking.plants.prediction import EulerModel
from tracking.problem.scenario import load_scenario

# the filter of this module (safety.method = sampled); the default method is the computed
# probability filter (tests/test_safe_probability.py)
SAMPLED = {"filter": True, "method": "sampled"}


def run_baseline(seed: int, safety: dict | None, scenario=None):
    sc = scenario or load_scenario("lissajous")
    return run(sc, make_simulator("kinematic", sc, noise=True),
               make_controller("baseline", None, safety), seed=seed)


@pytest.mark.parametrize("method", ["sampled", "probability"])
def test_baseline_with_the_filter_drives_the_default_scenario_without_a_collision(method):
    off = [run_baseline(s, None) for s in range(5)]
    on = [run_baseline(s, {"filter": True, "method": method}) for s in range(20)]
    assert sum(r.metrics["collisions"] > 0 for r in off) >= 4  # the baseline knows no obstacles
    assert all(r.metrics["collisions"] == 0 for r in on)
    assert min(r.metrics["min_clearance"] for r in on) > 0.0
    assert all(r.counters["interventions"] > 0 for r in on)
    assert all("interventions" not in r.counters for r in off)


def test_the_filter_keeps_the_blind_baseline_further_out_in_mujoco():
    """MuJoCo, default scenario: with the filter's margin at 0 the baseline touched in
    seeds 8, 11, 15 and 17 (4 of 20, measured); the margin for a controller blind to
    obstacles (BLIND_MARGIN, by default) keeps it off. CEC and GPI keep their own margins,
    and the filter none beyond its noise tube."""
    from tracking.controllers.safety import BLIND_MARGIN
    from tracking.plants import plant_scenario

    sc = plant_scenario("mujoco", load_scenario("lissajous"))
    for seed in (8, 11, 15, 17):
        ctrl = make_controller("baseline", None, SAMPLED)
        r = run(sc, make_simulator("mujoco", sc, noise=True), ctrl, seed=seed)
        assert r.metrics["collisions"] == 0, seed
        assert r.controller_info["safety"]["margin"] == BLIND_MARGIN > 0
    for name in ("cec", "gpi"):
        ctrl = make_controller(name, None, SAMPLED)
        ctrl.reset(load_scenario("lissajous"))
        assert ctrl.margin == 0.0 and ctrl.inner.avoids_obstacles
    fixed = make_controller("baseline", None, {**SAMPLED, "margin": 0.03})
    fixed.reset(load_scenario("lissajous"))
    assert fixed.margin == 0.03


def test_interventions_are_counted_in_the_result_file(cli, tmp_path):
    out = tmp_path / "r.json"
    code, _, err = cli("run", "--set", "safety.filter=true", "--seed", "3", "--quiet",
                       "--json", out)
    assert code == 0, err
    data = json.loads(out.read_text())
    assert data["controller"] == "baseline"
    assert data["metrics"]["collisions"] == 0
    n = data["counters"]["interventions"]
    assert n > 0 and data["controller_info"]["safety"]["interventions"] == n


def test_the_filter_keeps_the_nominal_control_far_from_everything():
    # a slow circle in an empty 20 m arena: nothing is ever within reach
    sc = load_scenario("circle", {"arena.obstacles": [], "arena.bounds": [-10, 10, -10, 10]})
    a = run_baseline(0, None, sc)
    b = run_baseline(0, SAMPLED, sc)
    assert b.counters["interventions"] == 0
    np.testing.assert_array_equal(a.controls, b.controls)


def test_an_intervention_replaces_a_control_that_would_hit_an_obstacle():
    sc = load_scenario("lissajous", {"arena.obstacles": [[1.0, 0.0, 0.3]],
                                     "robot.start": [0.0, 0.0, 0.0]})
    f = SafetyFilter(make_controller("baseline"), SafetyOptions(filter=True, method="sampled"))
    f.reset(sc, EulerModel())
    state = np.array([0.45, 0.0, 0.0])  # 0.25 m from the obstacle, facing it
    u = f.filter(state, np.array([1.0, 0.0]))  # full speed ahead: 0.5 m in 0.5 s
    assert f.interventions == 1
    nxt = EulerModel().step(state, u, np.zeros(2), sc.dt)
    assert sc.arena.clearance(nxt[:2]) > f.check.tube[0]
    assert f.filter(state, np.array([0.0, 1.0])).tolist() == [0.0, 1.0]  # turning is fine
    assert f.interventions == 1


@pytest.mark.parametrize("name", ["cec", "gpi"])
def test_the_filter_wraps_cec_and_gpi_and_keeps_their_names(name):
    options = ({"n_xy": 5, "xy_half_width": 1.0, "xy_center_spacing": 0.3, "n_theta": 6,
                "theta_center_spacing": 0.8, "n_v": 2, "n_w": 3, "cache": False}
               if name == "gpi" else None)
    sc = load_scenario("lissajous", {"time.duration": 10.0})
    ctrl = make_controller(name, options, SAMPLED)
    assert isinstance(ctrl, SafetyFilter) and ctrl.name == name
    result = run(sc, make_simulator("kinematic", sc, noise=True), ctrl, seed=0)
    assert result.controller == name
    assert result.counters["interventions"] == ctrl.interventions
    assert result.controller_info["safety"]["interventions"] == ctrl.interventions
    assert result.solver_failures == ctrl.inner.solver_failures


GPI_SMALL = {"n_xy": 5, "xy_half_width": 1.0, "xy_center_spacing": 0.3, "n_theta": 6,
             "theta_center_spacing": 0.8, "n_v": 2, "n_w": 3, "cache": False}


@pytest.mark.parametrize("name", ["cec", "gpi"])
def test_the_filters_intervention_reaches_the_wrapped_controller(name):
    """The loop owns the applied command: when the filter replaces the nominal control, the
    wrapped controller's next step starts from the command the plant received (its
    ``u_prev``), not from the one it proposed. A filter margin wider than the controller's
    own makes it intervene on the default scenario."""
    sc = load_scenario("lissajous", {"time.duration": 40.0})
    ctrl = make_controller(name, GPI_SMALL if name == "gpi" else None,
                           {**SAMPLED, "margin": 0.45})
    seen = []  # (previous command the inner controller starts from, its nominal control)
    inner_act = ctrl.inner.act

    def act(k, state):
        prev = ctrl.inner.u_prev.copy()
        u = inner_act(k, state)
        seen.append((prev, np.asarray(u, dtype=float).copy()))
        return u

    ctrl.inner.act = act
    result = run(sc, make_simulator("kinematic", sc, noise=True), ctrl, seed=0)
    assert result.counters["interventions"] > 0
    starts = np.array([s[0] for s in seen])
    nominal = np.array([s[1] for s in seen])
    np.testing.assert_array_equal(starts[1:], result.controls[:-1])
    replaced = np.flatnonzero(np.any(nominal[:-1] != result.controls[:-1], axis=1))
    assert len(replaced) == result.counters["interventions"] - (
        np.any(nominal[-1] != result.controls[-1]))
    assert np.any(starts[replaced + 1] != nominal[replaced])


def test_the_filter_works_through_the_suite_adapter():
    from tracking.interfaces import suite

    env = suite.load("diffdrive", "lissajous_noisy", task_kwargs={"random": 1})
    ctrl = make_controller("baseline", None, {"filter": True})
    result = suite.rollout(env, ctrl)
    plain = suite.rollout(suite.load("diffdrive", "lissajous_noisy",
                                     task_kwargs={"random": 1}), make_controller("baseline"))
    assert ctrl.counters()["interventions"] > 0
    assert result.metrics["min_clearance"] > plain.metrics["min_clearance"]


def test_the_vectorised_clearance_is_the_arenas():
    sc = load_scenario("lissajous", {"robot.radius": 0.1})
    check = ClearanceCheck(sc, EulerModel(), SafetyOptions(margin=0.0))
    p = np.random.default_rng(0).uniform(-3.5, 3.5, (50, 7, 2))
    np.testing.assert_allclose(check.clearance(p), sc.arena.clearance(p, 0.1), atol=1e-12)


def test_a_segment_passes_no_deeper_than_the_chord_sag_below_its_ends():
    sc = load_scenario("lissajous", {"arena.obstacles": [[0.0, 0.0, 0.2], [2.0, 2.0, 0.6]]})
    spacing = 0.3
    sag = chord_sag(sc, spacing)
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, (20000, 2))
    ang = rng.uniform(0, 2 * np.pi, 20000)
    b = a + spacing * np.stack([np.cos(ang), np.sin(ang)], -1)
    ends = np.minimum(sc.arena.clearances(a)[:, 0], sc.arena.clearances(b)[:, 0])
    keep = ends >= 0
    mid = np.linspace(0, 1, 41)[:, None, None]
    along = sc.arena.clearances(a[None] + mid * (b - a)[None])[..., 0].min(axis=0)
    assert np.all(along[keep] >= ends[keep] - sag - 1e-12)
    assert np.any(along[keep] < ends[keep] - 0.5 * sag)  # and the bound is not loose


@pytest.mark.parametrize("item, words", [
    ("safety.filtr=true", "safety.filtr: unknown option"),
    ("safety.filter=yes", "safety.filter: must be true or false"),
    ("safety.decay=0", "safety.decay: must be in (0, 1]"),
    ("safety.margin=-0.5", "safety.margin: must be a finite number >= 0 [m], or -1"),
])
def test_bad_safety_options_are_one_line_errors(cli, item, words):
    code, _, err = cli("run", "--set", item)
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1


def test_the_clearance_over_each_tiles_candidates_gives_the_same_values():
    """With 100 small obstacles, the filter's clearance of many sampled poses is taken
    over the obstacles that can be each pose's nearest (its tile's candidates); it must
    give every point's value over all of them, to the last bit, in tight clusters and in
    spreads across the arena."""
    from tracking.controllers.clearance import ClearancePolicy
    from tracking.experiments.bench.clutter import cluttered

    sc = cluttered("lissajous", 100, {})
    options = SafetyOptions(margin=ClearancePolicy.from_options(sc).filter_margin(False))
    check = ClearanceCheck(sc, EulerModel(), options)
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = rng.uniform(-2.8, 2.8, 2)
        spread = rng.uniform(0.05, 2.5)
        p = x + rng.uniform(-spread, spread, (30, 40, 2))
        walls = np.minimum(p - check._low, check._high - p).min(axis=-1)
        every = np.minimum(check._obstacles(p, check._centers, check._radii), walls)
        np.testing.assert_array_equal(check.clearance(p), every)
        np.testing.assert_array_equal(check.clearance(p[:2, :3]), every[:2, :3])  # few


def test_one_position_clearance_is_the_vectorised_one_to_the_bit():
    sc = load_scenario("lissajous")
    check = ClearanceCheck(sc, EulerModel(), SafetyOptions(margin=0.0))
    rng = np.random.default_rng(3)
    points = np.vstack([rng.uniform(-3.5, 3.5, (400, 2)),
                        np.array(sc.arena.obstacles)[:, :2]])  # obstacles' centres too
    vectorised = check.clearance(points)
    for q, c in zip(points, vectorised, strict=True):
        assert check.clearance_one(float(q[0]), float(q[1])) == c


@pytest.mark.parametrize("method", ["sampled", "probability"])
def test_the_filter_times_itself_apart_from_the_controller_it_wraps(method):
    """Each step's filter time leaves out the wrapped controller's act: one per step, each
    shorter than the loop's time of that step, the result file's figures made of them."""
    from tracking.plants.kinematic import KinematicSimulator

    sc = load_scenario("lissajous", {"time.duration": 10})
    f = make_controller("cec", None, {"filter": True, "method": method})
    result = run(sc, KinematicSimulator(sc, noise=True), f, seed=0)
    own = np.asarray(f.filter_times)
    assert len(own) == sc.steps and np.all(own > 0)
    assert np.all(own < result.step_times_s)
    figures = result.controller_info["safety"]["filter_ms"]
    assert figures["median"] == pytest.approx(np.median(own) * 1e3)
    assert figures["median"] < result.metrics["step_time_ms"]["median"]
