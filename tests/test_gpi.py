"""GPI: the discretised problem, the solver, the controller and policy files."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from tracking.cli import main
from tracking.controllers import make_controller
from tracking.errors import OptionError, UserError
from tracking.gpi import solve_policy
from tracking.gpi.grid import hat_gauss_band, hat_gauss_periodic, stretched_axis
from tracking.gpi.options import GPIOptions
from tracking.gpi.policy_file import check_compatible, load_policy, save_policy
from tracking.gpi.problem import Problem
from tracking.gpi.solver import evaluation_sweep, solve
from tracking.run import run
from tracking.scenario import load_scenario
from tracking.sim import make_simulator

PERIOD = 4  # time slices of the tiny problem


def tiny_scenario():
    """A circle lapped in 4 steps, with noise large enough to spread over several nodes."""
    speed = 2 * math.pi * 1.5 / (PERIOD * 0.5)
    return load_scenario("circle", {"reference.speed": speed, "noise.sigma": [0.3, 0.2, 0.4]})


TINY = GPIOptions(n_xy=5, xy_half_width=1.0, xy_center_spacing=0.3, n_theta=6,
                  theta_center_spacing=0.8, n_v=2, n_w=3, tolerance=1e-10, cache=False)
# A small grid of the default scenario, solved in a few seconds.
SMALL = GPIOptions(n_xy=15, xy_center_spacing=0.08, n_theta=12, theta_center_spacing=0.3,
                   n_v=5, n_w=7, cache=False)


@pytest.fixture(scope="module")
def tiny():
    return Problem(tiny_scenario(), TINY)


def random_policy(problem: Problem, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, problem.grid.n_controls, problem.grid.shape).astype(np.int16)


@pytest.fixture(scope="module")
def small_policy(tmp_path_factory):
    """The default scenario solved on the small grid, saved to a file."""
    scenario = load_scenario("lissajous")
    data, sol, _ = solve_policy(scenario, SMALL)
    path = tmp_path_factory.mktemp("gpi") / "small.npz"
    save_policy(path, data)
    return scenario, data, sol, path


def test_transition_rows_sum_to_one_and_are_nonnegative(tiny):
    P, _ = tiny.transition_matrix(random_policy(tiny))
    assert P.shape == (tiny.grid.n_states + 1,) * 2
    assert P.data.min() >= 0.0
    np.testing.assert_allclose(np.asarray(P.sum(axis=1)).ravel(), 1.0, atol=1e-12)


def test_noise_spread_is_the_gaussian_expectation_of_the_interpolant():
    nodes = stretched_axis(1.0, 9, 0.15)
    rng = np.random.default_rng(1)
    f = rng.normal(size=nodes.size)
    mu, sigma = 0.83, 0.1  # near the edge: part of the mass leaves the grid
    start, w, out = hat_gauss_band(nodes, np.array(mu), sigma, 9, noise_band=8.0)
    z = mu + sigma * rng.standard_normal(400_000)
    inside = (z >= nodes[0]) & (z <= nodes[-1])
    mc_value = np.mean(np.where(inside, np.interp(z, nodes, f), 0.0))
    assert w.sum() + out == pytest.approx(1.0, abs=1e-12)
    assert out == pytest.approx(1.0 - inside.mean(), abs=3e-3)
    assert float(w @ f[start:start + 9]) == pytest.approx(mc_value, abs=5e-3)


def test_heading_spread_wraps_around_pi():
    nodes = np.linspace(-math.pi, math.pi, 8, endpoint=False)
    idx, w = hat_gauss_periodic(nodes, np.array(math.pi - 0.01), 0.05, 3, 3.0)
    assert set(idx.tolist()) >= {0, 7}  # both sides of the ±π seam
    assert w.sum() == pytest.approx(1.0)


def test_policy_evaluation_matches_direct_linear_solve(tiny):
    policy = random_policy(tiny, seed=3)
    P, c = tiny.transition_matrix(policy)
    direct = spla.spsolve(sp.identity(P.shape[0], format="csc") - tiny.gamma * P.tocsc(), c)
    pm = tiny.policy_matrices(policy)
    V = np.zeros(tiny.grid.shape)
    for _ in range(200):
        if evaluation_sweep(tiny, V, pm) < 1e-12:
            break
    np.testing.assert_allclose(V.ravel(), direct[:-1], rtol=1e-9, atol=1e-8)
    assert tiny.far_value[0] == pytest.approx(direct[-1])


def test_bellman_residual_decreases():
    sol = solve(Problem(tiny_scenario(), dataclasses.replace(TINY, method="vi")))
    r = sol.residuals
    assert sol.converged and r[-1] <= TINY.tolerance
    assert all(b <= a for a, b in zip(r, r[1:], strict=False))
    assert r[-1] < 1e-6 * r[0]


def test_gpi_and_value_iteration_reach_the_same_policy():
    sc = tiny_scenario()
    gpi = solve(Problem(sc, dataclasses.replace(TINY, method="gpi")))
    vi = solve(Problem(sc, dataclasses.replace(TINY, method="vi")))
    assert gpi.converged and vi.converged
    assert gpi.eval_sweeps > 0 and vi.eval_sweeps == 0
    np.testing.assert_array_equal(gpi.policy, vi.policy)
    np.testing.assert_allclose(gpi.values, vi.values, atol=1e-8)


def test_small_grid_tracks_the_default_scenario_without_collisions(small_policy):
    scenario, _, sol, path = small_policy
    assert sol.converged
    for seed in (0, 1):
        ctrl = make_controller("gpi", {"policy": str(path)})
        r = run(scenario, make_simulator("kinematic", scenario, noise=True), ctrl, seed=seed)
        assert r.metrics["collisions"] == 0
        assert r.metrics["tracking_error"] < 65.0  # measured 56.7-59.6; the baseline ~380
        assert r.metrics["solver_failures"] == 0


def test_policy_file_round_trip(small_policy, tmp_path):
    scenario, data, _, path = small_policy
    back = load_policy(path)
    np.testing.assert_array_equal(back.values, data.values)
    np.testing.assert_array_equal(back.policy, data.policy)
    np.testing.assert_array_equal(back.grid.theta, data.grid.theta)
    assert back.fingerprint == scenario.fingerprint()
    assert back.solver_options == SMALL.solver_dict()
    opts = check_compatible(back, path, scenario, GPIOptions(policy=str(path)))
    assert opts.n_xy == SMALL.n_xy  # the file's grid is taken when the run sets none


def test_policy_for_another_scenario_is_refused(small_policy):
    _, _, _, path = small_policy
    other = load_scenario("lissajous", {"cost.q": 20.0})
    with pytest.raises(UserError, match="another scenario"):
        make_controller("gpi", {"policy": str(path)}).reset(other)


def test_policy_for_another_grid_is_refused(small_policy):
    scenario, _, _, path = small_policy
    ctrl = make_controller("gpi", {"policy": str(path), "n_xy": 41})
    with pytest.raises(UserError, match="gpi.n_xy=15"):
        ctrl.reset(scenario)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "not_a_policy"])
def test_corrupt_policy_file_is_a_clear_error(small_policy, tmp_path, damage, capsys):
    _, _, _, path = small_policy
    bad = tmp_path / "bad.npz"
    raw = path.read_bytes()
    if damage == "garbage":
        bad.write_bytes(b"this is not a zip file at all")
    elif damage == "truncated":
        bad.write_bytes(raw[: len(raw) // 2])
    else:
        np.savez(bad, values=np.zeros(3))
    with pytest.raises(UserError, match="GPI policy file"):
        load_policy(bad)
    assert main(["run", "--controller", "gpi", "--policy", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0]


def test_gpi_solve_command_writes_a_policy_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "p.npz"
    sets = ["--set", "gpi.n_xy=7", "--set", "gpi.xy_center_spacing=0.3", "--set",
            "gpi.n_theta=6", "--set", "gpi.theta_center_spacing=0.8"]
    assert main(["gpi", "solve", *sets, "--out", str(out), "--quiet"]) == 0
    data = load_policy(out)
    assert data.grid.shape == (100, 7, 7, 6)
    assert main(["gpi", "solve", *sets, "--out", str(out), "--quiet"]) == 2
    assert "file exists" in capsys.readouterr().err
    assert main(["run", "--controller", "gpi", "--policy", str(out), *sets, "--quiet"]) == 0


def test_policy_flag_is_only_for_gpi(capsys, tmp_path):
    assert main(["run", "--controller", "baseline", "--policy", str(tmp_path / "x.npz")]) == 2
    assert "only for --controller gpi" in capsys.readouterr().err


def test_leaving_the_grid_goes_to_the_far_state():
    nodes = stretched_axis(1.0, 7, 0.2)
    _, w, out = hat_gauss_band(nodes, np.array([1.5, 0.0, 0.99]), 0.04, 4, 3.0)
    assert out[0] == pytest.approx(1.0) and w[0].sum() == pytest.approx(0.0)
    assert out[1] == pytest.approx(0.0, abs=1e-12)
    assert 0.3 < out[2] < 0.7  # half the mass beyond the last node, none clipped onto it


def test_invalid_options_are_refused():
    with pytest.raises(OptionError, match="n_xy"):
        GPIOptions(n_xy=30)
    with pytest.raises(OptionError, match="xy_center_spacing"):
        GPIOptions(xy_center_spacing=1.0)
    with pytest.raises(UserError, match="max_memory_gb"):
        Problem(load_scenario("lissajous"), GPIOptions(max_memory_gb=0.01))


def test_lookahead_controls_stay_within_limits(small_policy):
    scenario, _, _, path = small_policy
    ctrl = make_controller("gpi", {"policy": str(path)})
    r = run(scenario, make_simulator("kinematic", scenario, noise=True), ctrl, seed=2)
    u_min, u_max = scenario.robot.u_min, scenario.robot.u_max
    assert np.all(r.controls >= u_min) and np.all(r.controls <= u_max)
    assert ctrl.info()["gpi"]["policy_source"] == str(path)
