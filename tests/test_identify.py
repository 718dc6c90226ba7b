"""Plant models: the kinematic plant's is the report's step, MuJoCo's is identified from the
compiled MJCF, open loop on the plant, and checked against fresh physics; its path ends at
its step; the cache key covers what the fit depends on and follows the model files; CEC
keeps the swept path clear; CEC and GPI in MuJoCo under noise do not collide."""

from __future__ import annotations

import json
import shutil

import casadi as ca
import numpy as np
import pytest

from tracking.controllers import make_controller
from tracking.experiments.run import run
from tracking.plants import make_simulator
from tracking.plants.actuated import ActuatedUnicycle
from tracking.plants.identify import (
    RECIPE,
    RECIPE_VERSION,
    Recipe,
    error_figures,
    excitation,
    identification_plant,
    identified,
    identify,
    plant_fingerprint,
    record,
    recorded_commands,
    replay,
)
from tracking.plants.mujoco_plant import plant_scenario
from tracking.plants.prediction import ArcModel, EulerModel
from tracking.plants.world import MODELS_DIR
from tracking.problem.scenario import load_scenario

# The identified model's parameters (rounded): a model with the wheels' response in it.
PARAMS = dict(radius=0.033, track=0.13, J_sigma=0.0051, J_delta=0.00486, tau_max=0.645,
              k_v=0.0925, g_v=0.995, g_w=0.997, g_wv=0.0216)


def test_kinematic_plant_predicts_with_the_reports_euler_step():
    sim = make_simulator("kinematic", load_scenario("lissajous"))
    model = sim.prediction_model()
    assert isinstance(model, EulerModel)
    rng = np.random.default_rng(3)
    x = rng.uniform(-2, 2, (50, 3))
    u = rng.uniform([0, -1], [1, 1], (50, 2))
    dt = 0.5
    report = np.stack([x[:, 0] + dt * np.cos(x[:, 2]) * u[:, 0],
                       x[:, 1] + dt * np.sin(x[:, 2]) * u[:, 0],
                       x[:, 2] + dt * u[:, 1]], axis=-1)
    np.testing.assert_allclose(model.step(x, u, None, dt), report, rtol=0, atol=1e-15)


def test_arc_model_is_the_exact_unicycle():
    """The arc against a fine Euler integration of the continuous unicycle."""
    x0, u, dt = np.array([0.3, -0.2, 0.7]), np.array([0.8, -0.9]), 0.5
    x = x0.copy()
    for _ in range(20000):
        x = x + (dt / 20000) * np.array([np.cos(x[2]) * u[0], np.sin(x[2]) * u[0], u[1]])
    np.testing.assert_allclose(ArcModel().step(x0, u, None, dt), x, atol=1e-4)


@pytest.fixture(scope="module")
def fresh_ident():
    """A fit made now from the plant (not read from any cache), so a broken fit fails."""
    return identify()


def test_identified_model_predicts_fresh_mujoco_rollouts(fresh_ident):
    """The physics is the oracle: excitation the fit never saw (another seed), reversals
    and corner steps included."""
    plant, sc = identification_plant()
    rng = np.random.default_rng(2024)
    data = record(plant, excitation(rng, 200, sc.robot.u_min, sc.robot.u_max), 0)
    reversals = np.abs(data.u[:, 1] - data.u_prev[:, 1]) > 1.0
    assert reversals.sum() >= 10  # the data does hold sharp ω reversals
    figs = error_figures(fresh_ident.model, data, sc.dt)
    assert figs["one_step_position_rms_m"] <= 0.005
    assert figs["one_step_heading_rms_rad"] <= 0.005
    euler = error_figures(EulerModel(), data, sc.dt)
    assert euler["one_step_position_rms_m"] > 5 * figs["one_step_position_rms_m"]
    assert euler["horizon_heading_rms_rad"] > 3 * figs["horizon_heading_rms_rad"]
    # The replayed closed-loop check run, held out of the fit, is predicted as well.
    assert fresh_ident.closed_loop["transitions"] == len(recorded_commands("check"))
    assert fresh_ident.closed_loop["one_step_position_rms_m"] <= 0.005
    assert fresh_ident.closed_loop["one_step_heading_rms_rad"] <= 0.005


def test_the_recorded_closed_loop_commands_replay_open_loop_deterministically():
    """The identification runs no controller: the CEC runs' commands come from the
    package's data file and replay on the plant to the same transitions every time,
    clipped to the scenario's control box."""
    plant, sc = identification_plant()
    for name in ("train", "check", "benchmark"):
        u = recorded_commands(name)
        assert u.shape == (240, 2)
        assert np.all(u >= sc.robot.u_min - 1e-12) and np.all(u <= sc.robot.u_max + 1e-12)
        assert np.ptp(u[:, 1]) > 1.0  # turns both ways: not a held command
    a, b = replay(plant, sc, "check", 0), replay(plant, sc, "check", 0)
    assert np.array_equal(a.x1, b.x1) and np.array_equal(a.u, recorded_commands("check"))
    assert np.hypot(*(a.x1[-1, :2] - a.x0[0, :2])) > 1.0  # the plant did move
    narrow = load_scenario("lissajous", {"robot.v_range": [0.0, 0.4]})
    plant_n, sc_n = identification_plant(narrow)
    assert sc_n.robot.v_range == (0.0, 0.4)
    assert replay(plant_n, sc_n, "train", 0).u[:, 0].max() == pytest.approx(0.4)


def test_the_fingerprint_covers_the_control_box_period_timestep_and_recipe():
    """Bug: ``v_range`` [0, 1] and [0, 0.4] got one fingerprint, so whichever fit was
    cached first served both, though the excitation is drawn inside the box."""
    default = load_scenario("lissajous")
    fp = plant_fingerprint(default)
    assert plant_fingerprint() == fp == plant_fingerprint(default, recipe=RECIPE)
    others = [
        plant_fingerprint(load_scenario("lissajous", {"robot.v_range": [0.0, 0.4]})),
        plant_fingerprint(load_scenario("lissajous", {"robot.w_range": [-0.5, 0.5]})),
        plant_fingerprint(load_scenario("lissajous", {"time.dt": 0.25})),
        plant_fingerprint(default, timestep=0.0025),
        plant_fingerprint(default, recipe=Recipe(version=RECIPE_VERSION + 1)),
        plant_fingerprint(default, recipe=Recipe(substeps=RECIPE.substeps + 1)),
        plant_fingerprint(default, recipe=Recipe(steps=RECIPE.steps + 3)),
        plant_fingerprint(default, recipe=Recipe(seed=RECIPE.seed + 1)),
    ]
    assert len({fp, *others}) == 1 + len(others)


def test_path_ends_at_step_for_every_number_of_points_numpy_and_casadi():
    """Bug: the RK4 substeps changed with n, so ``path(...)[-1]`` missed ``step`` by
    millimetres (1.7 mm at n = 2 over the control box)."""
    model, dt = ActuatedUnicycle(**PARAMS), 0.5
    rng = np.random.default_rng(5)
    x = rng.uniform([-2, -2, -np.pi], [2, 2, np.pi], (300, 3))
    u = rng.choice([0.0, 0.5, 1.0], (300, 2)) * [1, 2] - [0, 1]  # corners and reversals
    up = rng.choice([0.0, 0.5, 1.0], (300, 2)) * [1, 2] - [0, 1]
    step = model.step(x, u, up, dt)
    X, U, UP = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("up", 2)
    sym_step = ca.Function("s", [X, U, UP], [model.step(X, U, UP, dt)])
    for n in range(1, 9):
        np.testing.assert_allclose(model.path(x, u, up, dt, n)[-1], step, rtol=0, atol=1e-9)
        sym_end = ca.Function("p", [X, U, UP], [model.path(X, U, UP, dt, n)[-1]])
        for i in range(0, 300, 37):
            end = np.asarray(sym_end(x[i], u[i], up[i])).ravel()
            np.testing.assert_allclose(end, step[i], rtol=0, atol=1e-9)
            np.testing.assert_allclose(np.asarray(sym_step(x[i], u[i], up[i])).ravel(),
                                       step[i], rtol=0, atol=1e-9)


def test_path_points_are_one_trajectory_whatever_the_number_of_points():
    """The instant s·dt has one pose for every n that samples it, and every path point is
    as close to a fine integration of the same equations as the step's end is."""
    model, fine, dt = ActuatedUnicycle(**PARAMS), ActuatedUnicycle(**PARAMS, substeps=400), 0.5
    g, gw = np.linspace(0, 1, 5), np.linspace(-1, 1, 5)
    grid = np.stack(np.meshgrid(g, gw, g, gw, indexing="ij"), axis=-1).reshape(-1, 4)
    u, up, x = grid[:, :2], grid[:, 2:], np.zeros((len(grid), 3))
    p2, p4, p8 = (model.path(x, u, up, dt, n) for n in (2, 4, 8))
    np.testing.assert_allclose(p4[1], p2[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(p8[5], p4[2], rtol=0, atol=1e-12)
    end_err = np.max(np.hypot(*(p8[-1] - fine.step(x, u, up, dt))[:, :2].T))
    assert 0 < end_err < 0.005
    for n in (2, 3, 7, 8):
        for a, b in zip(model.path(x, u, up, dt, n), fine.path(x, u, up, dt, n), strict=True):
            assert np.max(np.hypot(*(a - b)[:, :2].T)) <= end_err + 1e-9


def test_identification_cache_follows_the_model_files(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    models = tmp_path / "models"
    shutil.copytree(MODELS_DIR, models)
    scene = models / "scene.xml"
    robot = models / "diffdrive.xml"
    text = robot.read_text()
    assert 'forcerange="-0.7 0.7"' in text
    robot.write_text(text.replace('forcerange="-0.7 0.7"', 'forcerange="-0.6 0.6"'))
    first = identified(scene_xml=scene, quiet=True)
    files = list((tmp_path / "cache" / "tracking" / "identified").glob("*.json"))
    assert [f.stem for f in files] == [first.fingerprint]
    assert json.loads(files[0].read_text())["model"] == first.model.params()
    # The same files: the same fingerprint, nothing refitted.
    assert plant_fingerprint(scene_xml=scene) == first.fingerprint
    # A softer torque limit in the MJCF: a new fingerprint and a new fit.
    robot.write_text(text.replace('forcerange="-0.7 0.7"', 'forcerange="-0.45 0.45"'))
    second = identified(scene_xml=scene, quiet=True)
    assert second.fingerprint != first.fingerprint
    assert second.model.tau_max < first.model.tau_max
    stems = {f.stem for f in (tmp_path / "cache" / "tracking" / "identified").glob("*.json")}
    assert stems == {first.fingerprint, second.fingerprint}


def test_cec_keeps_the_swept_path_clear(write_scenario):
    """A reference through an obstacle: with path points the midpoint of every step CEC
    plans stays outside the inflated obstacle; without them some step's endpoints are
    clear while its straight path cuts it (so the check is what makes the difference)."""
    path = write_scenario("""
name = "swept"
[time]
duration = 40.0
[robot]
start = [1.2, 0.0, 1.5708]
[reference]
kind = "circle"
radius = 1.2
speed = 0.9
[arena]
obstacles = [[0.0, 1.2, 0.3], [-1.2, 0.0, 0.25]]
""")
    sc = load_scenario(path)
    pad = sc.robot.radius + 0.05
    cut = {}
    for points in (0, 1):
        ctrl = make_controller("cec", {"path_points": points, "margin": 0.05})
        res = run(sc, make_simulator("kinematic", sc, noise=False), ctrl, seed=0)
        x, u = res.states[:-1], res.controls
        mid = EulerModel().path(x, u, None, sc.dt, 2)[0]
        ends = sc.arena.clearances(res.states[1:, :2], pad)[..., 0]
        cut[points] = int(np.sum((sc.arena.clearances(mid[:, :2], pad)[..., 0] < -1e-3)
                                 & (ends >= -1e-3)))
    assert cut[0] > 0
    assert cut[1] == 0


@pytest.mark.parametrize("controller", ["cec", "gpi"])
def test_mujoco_controllers_do_not_collide_under_noise(controller):
    sc = plant_scenario(load_scenario("lissajous"))
    sim = make_simulator("mujoco", sc, noise=True)
    ctrl = make_controller(controller)
    for seed in (0, 1):
        res = run(sim.scenario, sim, ctrl, seed=seed)
        assert res.metrics["collisions"] == 0, (controller, seed)
        assert res.metrics["min_clearance"] > 0.0
        # It planned with the plant's identified model, not the Euler step.
        assert isinstance(ctrl.model, ActuatedUnicycle)
        assert ctrl.model == sim.prediction_model()


def test_the_first_mujoco_run_says_it_fits_the_model_unless_quiet(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    args = [sys.executable, "-m", "tracking", "run", "--sim", "mujoco", "--controller",
            "baseline", "--set", "time.duration=1"]
    quiet = subprocess.run([*args, "--quiet"], capture_output=True, text=True, env=env)
    assert quiet.returncode == 0 and quiet.stderr == ""
    assert len(list((tmp_path / "cache" / "tracking" / "identified").glob("*.json"))) == 1
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache2")
    loud = subprocess.run(args, capture_output=True, text=True, env=env)
    assert loud.returncode == 0
    assert "fitting the MuJoCo plant's prediction model" in loud.stderr


def test_identified_models_path_array_is_its_path_on_numbers():
    """The CasADi evaluation of the identified model's path (the filters' hot path) gives
    the numpy evaluation of the same equations, for every broadcast the filters use."""
    from tracking.plants import make_simulator, plant_scenario
    from tracking.plants.prediction import PlantModel
    from tracking.problem.scenario import load_scenario

    sc = plant_scenario("mujoco", load_scenario("lissajous"))
    model = make_simulator("mujoco", sc, noise=False).prediction_model()
    rng = np.random.default_rng(3)
    for xs, us, ups in [((3,), (40, 2), (2,)), ((5, 3), (5, 2), (5, 2)),
                        ((4, 1, 3), (1, 6, 2), (6, 2)), ((3,), (2,), (2,))]:
        x, u, up = rng.normal(size=xs), rng.uniform(-1, 1, us), rng.uniform(-1, 1, ups)
        for n in (1, 3, 4):
            fast = model.path_array(x, u, up, 0.5, n)
            slow = PlantModel.path_array(model, x, u, up, 0.5, n)
            assert fast.shape == slow.shape == np.broadcast_shapes(xs[:-1], us[:-1]) + (n, 3)
            np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.path_array(np.zeros(3), [0.5, 0.2], None, 0.5, 2)[-1],
                               model.step(np.zeros(3), np.array([0.5, 0.2]), None, 0.5),
                               atol=1e-12)
