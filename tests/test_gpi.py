"""GPI: the discretised problem, the solver, the controller and policy files."""

from __future__ import annotations

import dataclasses
import math
import os
import stat

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from tracking.controllers import make_controller
from tracking.controllers.gpi import solve_policy
from tracking.controllers.gpi.grid import hat_gauss_band, hat_gauss_periodic, stretched_axis
from tracking.controllers.gpi.options import GPIOptions
from tracking.controllers.gpi.policy_file import check_compatible, load_policy, save_policy
from tracking.controllers.gpi.problem import Problem
from tracking.controllers.gpi.solver import evaluation_sweep, solve
from tracking.core.errors import OptionError, UserError
from tracking.experiments.run import run
from tracking.interfaces.cli import main
from tracking.plants import make_simulator
from tracking.problem.scenario import load_scenario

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
        # a regression ceiling: measured 53.3-54.3 with the tuned defaults (cost and the
        # 0.15 m penalty ramp; 56.7-59.6 with the report's cost); the baseline ~380
        assert r.metrics["tracking_error"] < 58.0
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


def test_plan_rolls_the_policy_forward_without_noise_and_counts_nothing(small_policy):
    from tracking.controllers.gpi.controller import PLAN_STEPS
    from tracking.problem.dynamics import unicycle_step

    scenario, _, _, path = small_policy
    ctrl = make_controller("gpi", {"policy": str(path)})
    ctrl.reset(scenario)
    assert ctrl.plan() is None
    state = np.array(scenario.robot.start)
    u = ctrl.act(0, state)
    plan = ctrl.plan()
    assert plan.shape == (PLAN_STEPS + 1, 2)
    np.testing.assert_array_equal(plan[0], state[:2])
    np.testing.assert_allclose(plan[1], unicycle_step(state, u, scenario.dt)[:2])
    assert ctrl.solver_failures == 0
    np.testing.assert_array_equal(ctrl.act(0, state), u)  # planning changed no state


def test_episode_past_scenario_steps_keeps_tracking_the_periodic_reference():
    from tracking.interfaces import suite

    env = suite.load("diffdrive", "lissajous", task_kwargs={"random": 0, "time_limit": 130})
    ctrl = make_controller("gpi", dict(dataclasses.asdict(TINY), lookahead_v=5, lookahead_w=7))
    r = suite.rollout(env, ctrl)
    scenario = env.task.scenario
    assert len(r.controls) == 260 > scenario.steps
    k = 250  # past the end: the reference is sampled there, the slice is k mod period
    ref = scenario.reference.sample([k])[0]
    np.testing.assert_allclose(ctrl.error(k, ref + [0.1, 0.0, 0.0]), [0.1, 0.0, 0.0],
                               atol=1e-12)
    assert ctrl._slice(k) == k % ctrl.data.grid.period


def test_finite_horizon_policy_holds_its_last_slice_past_the_end():
    sc = load_scenario("circle", {"reference.speed": 1.0, "time.duration": 5.0})
    assert sc.reference.period_steps is None
    ctrl = make_controller("gpi", dataclasses.asdict(TINY))
    ctrl.reset(sc)
    assert not ctrl.data.grid.periodic and ctrl.data.grid.period == sc.steps
    k = sc.steps + 7
    state = sc.reference.sample([k])[0]
    u = ctrl.act(k, state)
    assert np.all(u >= sc.robot.u_min) and np.all(u <= sc.robot.u_max)
    assert ctrl._slice(k) == sc.steps - 1
    np.testing.assert_allclose(ctrl.error(k, state), 0.0, atol=1e-12)


def test_reset_with_the_same_scenario_does_not_read_the_policy_file_again(small_policy,
                                                                          tmp_path):
    scenario, _, _, path = small_policy
    copy = tmp_path / "copy.npz"
    copy.write_bytes(path.read_bytes())
    ctrl = make_controller("gpi", {"policy": str(copy)})
    ctrl.reset(scenario)
    first = ctrl.data
    copy.unlink()
    ctrl.reset(scenario)  # the same scenario: the policy in memory, the file not needed
    assert ctrl.data is first
    other = load_scenario("lissajous", {"cost.q": 20.0})
    with pytest.raises(UserError, match="no such policy file"):
        ctrl.reset(other)  # another scenario goes back to the file


def test_reset_with_another_scenario_solves_its_own_policy():
    sc = tiny_scenario()
    other = load_scenario("circle", {"reference.speed": sc.reference.speed,
                                     "noise.sigma": [0.2, 0.2, 0.3]})
    ctrl = make_controller("gpi", dataclasses.asdict(TINY))
    ctrl.reset(sc)
    first = ctrl.data
    ctrl.reset(sc)
    assert ctrl.data is first  # not solved again
    ctrl.reset(other)
    assert ctrl.data is not first and ctrl.data.fingerprint == other.fingerprint()
    ctrl.reset(sc)
    assert ctrl.data.fingerprint == sc.fingerprint()


def _craft(a: dict[str, np.ndarray], case: str) -> None:
    if case == "values_as_strings":
        a["values"] = a["values"].astype(str)
    elif case == "version_text":
        a["version"] = np.array("abc")
    elif case == "period_zero":
        a["period"] = np.array(0)  # with arrays of that shape: only the period is wrong
        a["values"], a["policy"] = a["values"][:0], a["policy"][:0]
        a["far_value"] = a["far_value"][:1]
    elif case == "x_all_zeros":
        a["x"] = np.zeros_like(a["x"])
    elif case == "far_value_nan":
        a["far_value"] = np.full_like(a["far_value"], np.nan)
    elif case == "theta_reversed":
        a["theta"] = a["theta"][::-1].copy()
    elif case == "theta_beyond_pi":
        a["theta"] = a["theta"] + (math.pi - a["theta"][-1])  # the last node at +π
    elif case == "terminal_value_inf":
        a["terminal_value"] = np.full_like(a["terminal_value"], np.inf)
    elif case == "policy_index_too_large":
        a["policy"] = np.full_like(a["policy"], 999)
    elif case == "values_wrong_shape":
        a["values"] = a["values"][:, :-1]


CRAFTED = {"values_as_strings": "values", "version_text": "version",
           "period_zero": "period", "x_all_zeros": "x nodes",
           "far_value_nan": "far_value", "theta_reversed": "theta",
           "theta_beyond_pi": "theta", "terminal_value_inf": "terminal_value",
           "policy_index_too_large": "policy indices", "values_wrong_shape": "values shape"}


@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_crafted_policy_file_is_refused_in_one_line(small_policy, tmp_path, case, capsys):
    _, _, _, path = small_policy
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    _craft(arrays, case)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    assert main(["run", "--controller", "gpi", "--policy", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0], err
    assert CRAFTED[case] in err[0].split(str(bad), 1)[1], err  # says what is wrong


def test_policy_file_mode_follows_the_umask(small_policy, tmp_path):
    _, data, _, _ = small_policy
    old = os.umask(0o027)
    try:
        save_policy(tmp_path / "a.npz", data)
        os.umask(0o002)
        save_policy(tmp_path / "b.npz", data)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.npz").stat().st_mode) == 0o640
    assert stat.S_IMODE((tmp_path / "b.npz").stat().st_mode) == 0o664


def test_bench_gpi_refuses_zero_seeds(small_policy, capsys):
    _, _, _, path = small_policy
    assert main(["bench", "gpi", "--seeds", "0", "--policy", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seeds" in err[0]


def test_too_many_nodes_blames_the_key_that_was_set(cli):
    code, _, err = cli("run", "--controller", "gpi", "--set", "gpi.n_xy=100001")
    assert code == 2 and err.count("\n") == 1
    assert "gpi.n_xy: must be <= 61" in err and "got 100001" in err
    code, _, err = cli("run", "--controller", "gpi", "--set", "gpi.xy_center_spacing=1.0")
    assert code == 2 and "gpi.xy_center_spacing: must be <= 0.1 m" in err
    code, _, err = cli("run", "--controller", "gpi", "--set", "gpi.n_theta=100")
    assert code == 2 and "gpi.n_theta: must be <= 52" in err
    assert GPIOptions(n_xy=61).n_xy == 61 and GPIOptions(n_theta=52).n_theta == 52


def test_a_policy_for_another_plant_gives_the_exact_command_that_fits(tmp_path, cli):
    import shlex

    tiny = ["--set", "gpi.n_xy=5", "--set", "gpi.xy_half_width=1.0", "--set",
            "gpi.xy_center_spacing=0.3", "--set", "gpi.n_theta=6", "--set",
            "gpi.theta_center_spacing=0.8", "--set", "gpi.n_v=2", "--set", "gpi.n_w=3"]
    policy = tmp_path / "p.npz"
    assert cli("gpi", "solve", *tiny, "--out", policy, "--quiet")[0] == 0  # kinematic
    run_args = ["run", "--controller", "gpi", "--sim", "mujoco", "--policy", str(policy),
                "--set", "time.duration=5", "--set", "gpi.online=policy", *tiny, "--quiet"]
    code, _, err = cli(*run_args)
    assert code == 2 and err.count("\n") == 1 and "another scenario or plant" in err
    command = err.split("`")[-2]
    words = shlex.split(command)
    assert words[:7] == ["tracking", "gpi", "solve", "--scenario", "lissajous", "--sim",
                         "mujoco"]
    assert "time.duration=5" in words and "gpi.n_xy=5" in words
    assert "gpi.online=policy" not in words  # online options do not define the problem
    assert cli(*words[1:])[0] == 0  # the command given, as given
    assert cli(*run_args)[0] == 0


def _hat_corners(nodes, z):
    """Linear interpolation of points ``z`` on ``nodes``: the lower node index and the
    weight of the upper one; ``inside`` is False beyond the first or last node."""
    inside = (z >= nodes[0]) & (z <= nodes[-1])
    i = np.clip(np.searchsorted(nodes, z, side="right") - 1, 0, len(nodes) - 2)
    return i, (z - nodes[i]) / (nodes[i + 1] - nodes[i]), inside


def _periodic_hat_corners(nodes, z):
    """The same on the periodic heading axis [-π, π): the upper node wraps to 0."""
    ext = np.append(nodes, nodes[0] + 2 * math.pi)
    zw = (z - nodes[0]) % (2 * math.pi) + nodes[0]
    i = np.clip(np.searchsorted(ext, zw, side="right") - 1, 0, len(nodes) - 1)
    return i, (zw - ext[i]) / (ext[i + 1] - ext[i])


def _monte_carlo_next(problem, t, i, j, k, control, samples=100_000, seed=0):
    """Sampled next-state distribution of state (t, i, j, k) under ``control``: the
    noise-free ``error_step`` plus Gaussian noise, interpolated onto the grid by the
    functions above. Returns (joint weights (nx, ny, nθ), probability of leaving)."""
    from tracking.problem.dynamics import error_step

    g, sc = problem.grid, problem.scenario
    refs = sc.reference.sample(np.arange(g.period + 1))
    e = np.array([g.x[i], g.y[j], g.theta[k]])
    mean = error_step(e, control, refs[t], refs[t + 1], sc.dt)
    rng = np.random.default_rng(seed)
    z = mean + rng.standard_normal((samples, 3)) * np.asarray(sc.noise.sigma)
    ix, fx, in_x = _hat_corners(g.x, z[:, 0])
    iy, fy, in_y = _hat_corners(g.y, z[:, 1])
    ith, fth = _periodic_hat_corners(g.theta, z[:, 2])
    inside = in_x & in_y
    joint = np.zeros(g.shape[1:])
    for dx, wx in ((0, 1 - fx), (1, fx)):
        for dy, wy in ((0, 1 - fy), (1, fy)):
            for dth, wth in ((0, 1 - fth), (1, fth)):
                np.add.at(joint, (ix[inside] + dx, iy[inside] + dy,
                                  (ith[inside] + dth) % len(g.theta)),
                          (wx * wy * wth)[inside])
    return joint / samples, 1.0 - float(np.mean(inside))


@pytest.fixture(scope="module")
def spread():
    """A circle lapped in 8 steps on a small grid that keeps most of the next-state mass,
    with noise spreading it over several nodes per axis."""
    scenario = load_scenario("circle", {
        "reference.radius": 0.5, "reference.center": [0.0, 0.0], "robot.start": [0.5, 0, 1.6],
        "reference.speed": 2 * math.pi * 0.5 / 4.0, "noise.sigma": [0.15, 0.12, 0.3],
        # a control cost (R = I, up to 2 here) well above the Monte Carlo check's error
        "cost.R": 1.0})
    assert scenario.reference.period_steps == 8
    return Problem(scenario, GPIOptions(n_xy=9, xy_half_width=1.0, xy_center_spacing=0.2,
                                        n_theta=8, theta_center_spacing=0.6, n_v=3, n_w=3,
                                        cache=False))


def test_transition_rows_match_monte_carlo_samples_of_the_model(spread):
    tiny = spread
    policy = random_policy(tiny, seed=5)
    P, _ = tiny.transition_matrix(policy)
    g = tiny.grid
    T, nx, ny, nth = g.shape
    S = nx * ny * nth
    controls = tiny.controls.reshape(-1, 2)
    rng = np.random.default_rng(2)
    checked = 0
    for t, i, j, k in zip(rng.integers(0, T, 12), rng.integers(2, nx - 2, 12),
                          rng.integers(2, ny - 2, 12), rng.integers(0, nth, 12), strict=True):
        row = P[t * S + (i * ny + j) * nth + k].toarray().ravel()
        n = tiny.next_slice(int(t))
        model_row = row[n * S:(n + 1) * S].reshape(nx, ny, nth)
        a = policy[t, i, j, k]
        joint, p_out = _monte_carlo_next(tiny, t, i, j, k, controls[a],
                                         seed=int(t * 1000 + i * 100 + j * 10 + k))
        # total variation distance to the sampled distribution (sampling error about 0.003)
        tv = 0.5 * (np.abs(model_row - joint).sum() + abs(row[-1] - p_out))
        assert tv < 0.01
        assert np.abs(np.delete(row, np.r_[n * S:(n + 1) * S, len(row) - 1])).max() == 0.0
        # the check can tell: the next control's distribution is far from this row
        other, _ = _monte_carlo_next(tiny, t, i, j, k, controls[(a + 1) % len(controls)])
        checked += joint.sum() > 0.5 and 0.5 * np.abs(model_row - other).sum() > 0.1
    assert checked >= 8


def test_q_values_match_monte_carlo_expected_cost(spread):
    from tracking.problem.dynamics import control_cost, terminal_cost

    tiny = spread
    g, sc = tiny.grid, tiny.scenario
    rng = np.random.default_rng(4)
    V = rng.uniform(0.0, 50.0, g.shape)
    refs = sc.reference.sample(np.arange(g.period + 1))
    for t, i, j, k in [(0, 4, 4, 4), (3, 3, 5, 0), (7, 5, 2, 6)]:
        n = tiny.next_slice(t)
        vfar = float(tiny.far_value[t + 1])
        Q = tiny.q_values(t, k, tiny.blend(t, V[n]), vfar)  # (nx, ny, nv, nw)
        e = np.array([g.x[i], g.y[j], g.theta[k]])
        clearance = sc.arena.clearance(e[:2] + refs[t, :2], sc.robot.radius)
        o = tiny.options  # the penalty ramps from 0 at `margin` clearance to full at 0
        frac = np.clip((o.margin - clearance) / o.margin, 0, 1) if o.margin > 0 else \
            float(clearance < 0)
        penalty = o.collision_penalty * float(frac)
        for a in range(len(g.v)):
            for b in range(len(g.w)):
                u = np.array([g.v[a], g.w[b]])
                joint, p_out = _monte_carlo_next(tiny, t, i, j, k, u, seed=a * 10 + b)
                expected = (float(terminal_cost(e, sc.cost.Q_matrix, sc.cost.q,
                                                sc.cost.heading)) + penalty
                            + float(control_cost(u, sc.cost.R_matrix))
                            + sc.cost.gamma * (np.sum(joint * V[n]) + p_out * vfar))
                # the sample's own error: the far state's share (worth vfar ~ 1000) is
                # a binomial estimate, the values' mean one over 100,000 draws of U(0, 50)
                se = sc.cost.gamma * (vfar * math.sqrt(p_out * (1 - p_out) / 100_000)
                                      + 50 / math.sqrt(12 * 100_000))
                assert Q[i, j, a, b] == pytest.approx(expected, rel=0.01, abs=max(0.3, 4 * se))


def test_gpi_pushed_off_its_grid_next_to_an_obstacle_recovers_without_a_collision():
    # The reference starts at (2, 0); the robot starts 3.2 m away (off the 1.5 m grid), facing
    # it across an obstacle: steering straight at the reference point drives through it.
    overrides = {"arena.obstacles": [[0.3, 0.0, 0.4]], "robot.start": [-1.2, 0.05, 0.0],
                 "time.duration": 30.0}
    sc = load_scenario("lissajous", overrides)
    ref0 = sc.reference.sample([0])[0]
    line = np.linspace(sc.robot.start[:2], ref0[:2], 50)
    assert sc.arena.clearance(line).min() < -0.3  # the old fallback's straight line
    ctrl = make_controller("gpi", dataclasses.asdict(SMALL))
    for seed, noise in [(0, False), (0, True), (1, True), (2, True)]:
        r = run(sc, make_simulator("kinematic", sc, noise=noise), ctrl, seed=seed)
        assert r.metrics["collisions"] == 0 and r.metrics["min_clearance"] > 0.0
        recoveries = r.counters["recoveries"]
        assert recoveries >= 2 and r.solver_failures == 0
        assert r.controller_info["gpi"]["recoveries"] == recoveries
        err = np.hypot(*(r.states[:, :2] - r.refs[:, :2]).T)
        assert err[-20:].max() < SMALL.xy_half_width  # back on the grid, and staying


# --------------------------------------------------------------------------- automatic grid

# A 0.5 m circle lapped in 10 steps: the default grid (10 x 31 x 31 x 22) needs about
# 0.15 GB, so a 0.05 GB limit makes the automatic grid shrink, and the solve stays quick.
SMALL_LAP = ["--scenario", "circle", "--set", "reference.radius=0.5", "--set",
             f"reference.speed={2 * math.pi * 0.5 / 5.0}", "--set", "time.duration=5"]


def test_a_default_grid_over_the_memory_limit_shrinks_to_fit_and_says_so(cli, tmp_path,
                                                                           monkeypatch):
    from tracking.controllers.gpi.policy_file import cache_path
    from tracking.controllers.gpi.problem import fit_grid, problem_memory
    from tracking.experiments.arguments import parse_sets

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    out = tmp_path / "r.json"
    code, _, err = cli("run", *SMALL_LAP, "--controller", "gpi", "--set",
                       "gpi.max_memory_gb=0.05", "--json", out)
    assert code == 0, err
    lines = [line for line in err.splitlines() if "reduced grid" in line]
    assert len(lines) == 1 and "over gpi.max_memory_gb = 0.05" in lines[0]
    info = __import__("json").loads(out.read_text())["controller_info"]["gpi"]
    assert info["grid_reduced"] == lines[0]
    scenario = load_scenario("circle", parse_sets(SMALL_LAP[3::2])[0])
    fitted, note = fit_grid(scenario, GPIOptions(max_memory_gb=0.05))
    grid, need = problem_memory(scenario, fitted)
    assert note == lines[0] and need <= 0.05e9 < problem_memory(scenario, GPIOptions())[1]
    assert info["grid"] == grid.describe() and (fitted.n_xy, fitted.n_theta) < (31, 22)
    # the cache holds it under the reduced grid's key, and a second run reads it from there
    assert cache_path(scenario, fitted).is_file()
    assert not cache_path(scenario, GPIOptions()).exists()
    code, _, err = cli("run", *SMALL_LAP, "--controller", "gpi", "--set",
                       "gpi.max_memory_gb=0.05", "--json", out, "--force")
    info = __import__("json").loads(out.read_text())["controller_info"]["gpi"]
    assert code == 0 and info["policy_source"].startswith("cache ")
    assert info["grid_reduced"] == lines[0] and info["grid"] == grid.describe()


def test_an_explicit_grid_over_the_memory_limit_is_still_refused(cli, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    for key in ("gpi.n_xy=29", "gpi.noise_band=3.5"):
        code, _, err = cli("run", *SMALL_LAP, "--controller", "gpi", "--set",
                           "gpi.max_memory_gb=0.05", "--set", key, "--quiet")
        assert code == 2 and len(err.strip().splitlines()) == 1
        assert "over gpi.max_memory_gb = 0.05" in err and "reduced" not in err
    code, _, err = cli("gpi", "solve", *SMALL_LAP, "--set", "gpi.max_memory_gb=0.05",
                       "--set", "gpi.n_xy=29", "--out", tmp_path / "p.npz", "--quiet")
    assert code == 2 and "needs about" in err and not (tmp_path / "p.npz").exists()


def test_gpi_solve_shrinks_a_default_grid_over_the_limit(cli, tmp_path):
    out = tmp_path / "p.npz"
    code, _, err = cli("gpi", "solve", *SMALL_LAP, "--set", "gpi.max_memory_gb=0.05",
                       "--out", out, "--quiet")
    assert code == 0, err
    data = load_policy(out)
    assert data.grid.shape[1] < 31 and "reduced grid" in data.info["grid_reduced"]
    assert data.info["memory_estimate_bytes"] <= 0.05e9


def test_the_automatic_grid_follows_its_documented_order():
    from tracking.controllers.gpi.problem import fit_grid, problem_memory

    sc = load_scenario("lissajous", {"time.dt": 0.25, "noise.sigma": [0.08, 0.08, 0.008],
                                     "robot.radius": 0.15})
    assert problem_memory(sc, GPIOptions())[1] > 4e9  # the refused case of issue 18
    fitted, note = fit_grid(sc, GPIOptions())
    assert problem_memory(sc, fitted)[1] <= 0.9 * 4e9 and "n_xy=" in note
    # by turns from (31, 22): n_xy first, never more than one step apart
    assert (31 - fitted.n_xy) // 2 - (22 - fitted.n_theta) // 2 in (0, 1)
    assert (fitted.n_v, fitted.n_w) == (6, 11)
    assert fit_grid(load_scenario("lissajous"), GPIOptions()) == (GPIOptions(), None)
