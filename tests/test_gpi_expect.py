"""GPI's compiled look-ahead expectation against the numpy code it stands for: the same
values on random next errors (in the grid, beyond its ends, across the heading's wrap),
and the same decisions in closed loop on both plants."""

import math

import numpy as np
import pytest

from tracking.controllers import make_controller
from tracking.controllers.gpi import controller as gpi_controller
from tracking.core import codegen
from tracking.experiments.run import run
from tracking.plants import make_simulator, plant_scenario
from tracking.problem.scenario import load_scenario

# A small grid of the default scenario, solved in a few seconds.
SMALL = {"n_xy": 15, "xy_center_spacing": 0.08, "n_theta": 12, "theta_center_spacing": 0.3,
         "n_v": 5, "n_w": 7, "cache": False}
SIGMAS = {"default": None, "wide": [0.3, 0.2, 0.4], "off": [0.0, 0.0, 0.0]}


@pytest.fixture(scope="module", autouse=True)
def compiling():
    """Compiling on (the suite turns it off for CEC's long compiles; this one takes
    a split second)."""
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler on PATH: the compiled path cannot be built here")
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv(codegen.SWITCH_ENV, raising=False)
        codegen.compiled_library.cache_clear()
        yield
    codegen.compiled_library.cache_clear()


@pytest.fixture(scope="module")
def controllers():
    """GPI on the small grid for each noise of ``SIGMAS``, solved once for the module."""
    made = {}

    def get(name):
        if name not in made:
            sigma = SIGMAS[name]
            scenario = load_scenario("lissajous", None if sigma is None
                                     else {"noise.sigma": sigma})
            ctrl = make_controller("gpi", SMALL)
            ctrl.reset(scenario)
            assert ctrl._expect is not None, "no C compiler: nothing compiled to test"
            made[name] = ctrl
        return made[name]

    return get


def _next_errors(ctrl, n, rng):
    g = ctrl.data.grid
    span = np.array([g.x[-1], g.y[-1]])
    mu = np.empty((n, 3))
    mu[:, :2] = rng.uniform(-1.3, 1.3, (n, 2)) * span  # some beyond the grid's ends
    mu[:, 2] = rng.uniform(-3.5 * math.pi, 3.5 * math.pi, n)  # wrapped more than once
    mu[:8, 2] = math.pi + rng.normal(0.0, 1e-9, 8)  # at the seam
    mu[8:40, :2] *= 4.0  # far off the grid: no mass left inside
    return mu


@pytest.mark.parametrize("noise", list(SIGMAS))
def test_compiled_expectation_equals_numpy_on_any_next_error(controllers, noise):
    ctrl = controllers(noise)
    rng = np.random.default_rng(1)
    for t in (0, 7, ctrl.data.grid.period - 1):
        Vn, vfar = ctrl._next(t)
        mu = _next_errors(ctrl, 400, rng)
        ev, stay = ctrl._expect(Vn, mu, vfar)
        want_ev, want_stay = ctrl._banded(Vn, mu, vfar)
        scale = float(np.abs(Vn).max())
        np.testing.assert_allclose(stay, want_stay, rtol=0, atol=1e-13)
        np.testing.assert_allclose(ev, want_ev, rtol=1e-12, atol=1e-12 * scale)
        assert (stay < 1e-9).any() and (stay > 0.5).any()  # both cases were met


@pytest.mark.parametrize("noise", ["default", "wide"])
def test_compiled_factored_expectation_equals_numpy(controllers, noise):
    ctrl = controllers(noise)
    rng = np.random.default_rng(2)
    Vn, vfar = ctrl._next(3)
    mu = _next_errors(ctrl, 21 * 41, rng)
    d = np.empty((21, 41, 3))
    d[:, :, 0] = mu[:21, 0][:, None]
    d[:, :, 1] = mu[:21, 1][:, None]
    d[:, :, 2] = mu[:41, 2][None, :]
    ev, stay = ctrl._expect.factored(Vn, d[:, 0, 0], d[:, 0, 1], d[0, :, 2], vfar)
    want_ev, want_stay = ctrl._factored(d, Vn, vfar)
    np.testing.assert_allclose(stay, want_stay, rtol=0, atol=1e-13)
    np.testing.assert_allclose(ev, want_ev, rtol=1e-12, atol=1e-12 * float(np.abs(Vn).max()))


@pytest.mark.parametrize("sim", ["kinematic", "mujoco"])
def test_compiled_lookahead_makes_the_same_decisions(sim, monkeypatch):
    scenario = plant_scenario(sim, load_scenario("lissajous", {"time.duration": 40}))
    ctrl = make_controller("gpi", SMALL)
    compiled = run(scenario, make_simulator(sim, scenario, noise=True), ctrl, seed=3)
    assert ctrl._expect is not None
    monkeypatch.setattr(gpi_controller, "compiled_expectation", lambda *a: None)
    numpy = run(scenario, make_simulator(sim, scenario, noise=True), ctrl, seed=3)
    assert ctrl._expect is None  # the same policy (kept by the controller), scored in numpy
    np.testing.assert_array_equal(compiled.controls, numpy.controls)
    assert compiled.metrics["tracking_error"] == numpy.metrics["tracking_error"]
