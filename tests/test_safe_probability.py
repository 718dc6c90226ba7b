"""The safe-probability set and the filter on it (safety.method = probability): real sets,
real runs; the recursion and the rollouts that judge it are written out here."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from tracking.controllers import make_controller
from tracking.controllers.safe_probability import (
    ProbabilitySpec,
    SafeProbability,
    compute_probability,
    probability_for,
)
from tracking.controllers.safety import AVOIDING_DELTA, BLIND_DELTA
from tracking.experiments.run import run
from tracking.plants import make_simulator, plant_scenario
from tracking.plants.prediction import EulerModel
from tracking.problem.scenario import load_scenario

SCENARIO = "tracking/scenarios/generated/gen-11-000.toml"  # the baseline alone collides
PROBABILITY = {"filter": True, "method": "probability"}
LEVEL = 1.0 - BLIND_DELTA  # the filter's level by default for a controller blind to obstacles


@pytest.fixture(scope="module")
def scenario():
    return plant_scenario("kinematic", load_scenario(SCENARIO))


@pytest.fixture(scope="module")
def safe(cache, scenario) -> SafeProbability:
    return probability_for(scenario, EulerModel(), ProbabilitySpec())


def test_recursion_by_brute_force_on_a_coarse_grid():
    """V_{j+1}(x) = 1_free(x) · max_u (G * V_j)(nearest node of F(x, u)), node by node and
    control by control here, gives the set's values (to the 16-bit rounding). The noise is
    raised to spread over neighbouring cells of the coarse grid."""
    scenario = plant_scenario("kinematic", load_scenario(SCENARIO, {
        "noise.sigma": [0.1, 0.1, 0.05]}))
    spec = ProbabilitySpec(cell=0.25, headings=8, n_v=3, n_w=3, horizon=4, tol=0.0)
    fast = compute_probability(scenario, EulerModel(), spec)
    assert fast.info["steps"] == 4
    x, y, th = fast.x, fast.y, fast.theta
    X, Y = np.meshgrid(x, y, indexing="ij")
    clear = scenario.arena.clearance(np.stack([X, Y], -1), scenario.robot.radius)
    free = (clear >= 0.5 * math.hypot(fast.hx, fast.hy)).astype(float)
    s = [sig / h for sig, h in zip(scenario.noise.sigma, (fast.hx, fast.hy, fast.htheta),
                                   strict=True)]

    def blur(V):
        for axis, sig, mode in ((1, s[0], "constant"), (2, s[1], "constant"), (0, s[2], "wrap")):
            if sig > 1e-3:
                V = gaussian_filter1d(V, sig, axis=axis, mode=mode, cval=0.0, truncate=3.0)
        return V

    lo, hi = scenario.robot.u_min, scenario.robot.u_max
    U = [np.array([v, w]) for v in np.linspace(lo[0], hi[0], 3)
         for w in np.linspace(lo[1], hi[1], 3)]
    V = np.broadcast_to(free, (len(th),) + free.shape).copy()
    for _ in range(4):
        W, new = blur(V), np.zeros_like(V)
        for t, i, j in zip(*np.nonzero(V > 0), strict=True):
            best = 0.0
            for u in U:
                nx_ = np.array([x[i], y[j], th[t]]) + scenario.dt * np.array(
                    [math.cos(th[t]) * u[0], math.sin(th[t]) * u[0], u[1]])
                a = int(round((nx_[0] - x[0]) / fast.hx))
                b = int(round((nx_[1] - y[0]) / fast.hy))
                c = int(round((nx_[2] + math.pi) / fast.htheta)) % len(th)
                if 0 <= a < len(x) and 0 <= b < len(y):
                    best = max(best, W[c, a, b])
            new[t, i, j] = best * free[i, j]
        V = new
    assert 0.05 < (V > 0.999).mean() < (free > 0).mean()  # something is lost, not all
    np.testing.assert_allclose(fast.W[0], blur(V), atol=5 * 4 / 65535)


def test_doomed_state_is_unsafe_and_open_space_safe(safe, scenario):
    cx, cy, r = scenario.arena.obstacles[1]
    against = np.array([cx, cy - r - 0.03, math.pi / 2])  # 3 cm from it, facing it
    assert safe.at(against, np.zeros(2)) < 0.5
    for th in np.linspace(-math.pi, math.pi, 16, endpoint=False):
        assert safe.at(np.array([1.5, -2.0, th]), np.zeros(2)) >= LEVEL
    # facing an obstacle 0.35 m away is safe here: the robot can turn away before Gaussian
    # noise (σ 4 cm a period) brings it in; the robust kernel's worst case gives up 0.5 m
    facing = np.array([cx, cy - r - 0.35, math.pi / 2])
    assert safe.at(facing, np.zeros(2)) >= LEVEL


def test_greedy_rollouts_from_the_set_stay_clear_as_promised(safe, scenario):
    """300 states with W >= 1 − δ (the default δ, 1e-4), each rolled out for the horizon
    by the control of the highest W (the plant's Euler step, the scenario's Gaussian noise,
    continuous states, written out here): collisions are as rare as the set says, up to the
    grid's error."""
    rng = np.random.default_rng(7)
    p, t, i, j = np.nonzero(safe.W >= LEVEL)
    pick = rng.choice(len(i), 300, replace=False)
    lo, hi = scenario.robot.u_min, scenario.robot.u_max
    U = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 6), np.linspace(lo[1], hi[1], 11),
                             indexing="ij"), -1).reshape(-1, 2)
    sigma, dt, hit = np.asarray(scenario.noise.sigma), scenario.dt, 0
    for n in pick:
        x = np.array([safe.x[i[n]], safe.y[j[n]], safe.theta[t[n]]])
        for _ in range(20):
            nxt = x + dt * np.stack([np.cos(x[2]) * U[:, 0], np.sin(x[2]) * U[:, 0],
                                     U[:, 1]], -1)
            x = nxt[int(np.argmax(safe.at(nxt, U)))] + rng.normal(0.0, sigma)
            if scenario.arena.clearance(x[:2], scenario.robot.radius) < 0:
                hit += 1
                break
    assert hit <= 2  # 0.03 expected at δ = 1e-4; the grid's nearest-node error allowed


@pytest.mark.parametrize("sim", ["kinematic", "mujoco"])
def test_filtered_baseline_no_longer_collides(cache, sim):
    sc = plant_scenario(sim, load_scenario(SCENARIO))
    alone = run(sc, make_simulator(sim, sc), make_controller("baseline"), seed=0)
    assert alone.metrics["collisions"] > 0
    c = make_controller("baseline", None, PROBABILITY)
    res = run(sc, make_simulator(sim, sc), c, seed=0)
    assert res.metrics["collisions"] == 0 and res.metrics["min_clearance"] > 0.0
    info = c.info()["safety"]
    assert info["method"] == "probability" and info["delta"] == 1e-4
    assert info["interventions"] > 0 and c.counters()["interventions"] == info["interventions"]
    assert 0.5 < info["probability"]["safe_share"] < 1.0


def test_delta_by_controller_lets_cec_track_under_the_filter(cache):
    """safety.delta = -1 (the default): 1e-4 under a controller blind to obstacles, 1e-2
    under one that avoids them itself, whose plan a tighter level fights (CEC on the
    default scenario tracked 3.1× worse under 1e-4, measured); a δ given is kept."""
    sc = load_scenario("lissajous", {"time.duration": 60.0})
    alone, under = [], []
    for seed in (0, 1):
        alone.append(run(sc, make_simulator("kinematic", sc, noise=True),
                         make_controller("cec"), seed=seed).metrics["tracking_error"])
        c = make_controller("cec", None, {"filter": True})
        r = run(sc, make_simulator("kinematic", sc, noise=True), c, seed=seed)
        assert r.metrics["collisions"] == 0
        assert c.info()["safety"]["delta"] == AVOIDING_DELTA
        under.append(r.metrics["tracking_error"])
    assert np.mean(under) <= 1.2 * np.mean(alone)
    fixed = make_controller("cec", None, {"filter": True, "delta": 1e-3})
    fixed.reset(sc)
    assert fixed.delta == 1e-3
    blind = make_controller("baseline", None, {"filter": True})
    blind.reset(sc)
    assert blind.delta == BLIND_DELTA


def test_cli_plots_the_set_and_refuses_bad_options(cache, tmp_path, capsys):
    from tracking.interfaces.cli import main

    png = tmp_path / "p.png"
    assert main(["safety", "kernel", "--scenario", SCENARIO, "--set",
                 "safety.method=probability", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "safe probability:" in out and "probability >= 0.9999" in out
    assert f"-1: a blind controller's, {AVOIDING_DELTA:g} for CEC and GPI" in out
    assert png.stat().st_size > 10_000
    for bad, key in (("safety.delta=0", "safety.delta"), ("safety.horizon=0", "safety.horizon")):
        assert main(["safety", "kernel", "--scenario", SCENARIO, "--set",
                     "safety.method=probability", "--set", bad]) == 2
        err = capsys.readouterr().err
        assert key in err and len(err.strip().splitlines()) == 1


def test_one_pose_lookup_is_the_arrays(safe):
    rng = np.random.default_rng(2)
    y = np.column_stack([rng.uniform(-3.2, 3.2, 500), rng.uniform(-3.2, 3.2, 500),
                         rng.uniform(-4, 4, 500)])
    many = safe.value(y, np.zeros(500, dtype=int))
    assert [safe.value_one(q, 0) for q in y] == list(many)
    assert (many == 0).any() and (many > 0.999).any()  # off the grid and well inside


@pytest.mark.parametrize("sim", ["kinematic", "mujoco"])
def test_compiled_steps_give_numpys_set_to_the_bit(sim, monkeypatch):
    """The backward step in C (blur, 16-bit gather, swept-path mask, max) and in numpy give
    the same set, every value to the bit, on both plants (MuJoCo's lagged model with its
    swept-path masks, on a coarse grid) and with the noise wide enough to spread the blur."""
    from tracking.core import codegen

    if codegen.find_compiler() is None:
        pytest.skip("no C compiler on PATH: the compiled step cannot be built here")
    monkeypatch.delenv(codegen.SWITCH_ENV, raising=False)
    codegen.compiled_library.cache_clear()
    scenario = plant_scenario(sim, load_scenario(SCENARIO, {"noise.sigma": [0.08, 0.05, 0.2]}))
    model = make_simulator(sim, scenario, noise=False).prediction_model()
    spec = ProbabilitySpec(cell=0.1, headings=16, prev_v=3, prev_w=3, horizon=4, tol=0.0)
    fast = compute_probability(scenario, model, spec)
    slow = compute_probability(scenario, model, spec, compile=False)
    codegen.compiled_library.cache_clear()
    assert fast.info["compiled"] and not slow.info["compiled"]
    assert fast.info["steps"] == slow.info["steps"] == 4
    assert 0.05 < (fast.W >= LEVEL).mean() < 0.95  # a set with a boundary to get wrong
    np.testing.assert_array_equal(fast.W, slow.W)


def test_a_set_is_loaded_once_a_process_and_read_only(cache, scenario, monkeypatch):
    """A sweep's runs of one scenario share the set: asked again, the process gives the set
    it holds without reading its file (here: the file changed behind it is not read), a
    set of other options is its own, and only the last IN_MEMORY_SETS are held."""
    from tracking.controllers import kernel

    spec = ProbabilitySpec(cell=0.2, headings=8)
    first = probability_for(scenario, EulerModel(), spec)
    reads = []
    monkeypatch.setattr(SafeProbability, "load", classmethod(
        lambda cls, path: reads.append(path) or pytest.fail("read again")))
    assert probability_for(scenario, EulerModel(), spec) is first and not reads
    assert not first.W.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        first.W[0, 0, 0, 0] = 0.0
    monkeypatch.undo()
    other = probability_for(scenario, EulerModel(), ProbabilitySpec(cell=0.2, headings=12))
    assert other is not first and other.key != first.key
    assert len(kernel._IN_MEMORY) <= kernel.IN_MEMORY_SETS
    monkeypatch.setattr(kernel, "IN_MEMORY_SETS", 1)
    third = probability_for(scenario, EulerModel(), ProbabilitySpec(cell=0.25, headings=8))
    assert list(kernel._IN_MEMORY.values()) == [third]  # the others let go
