"""Plant models: the kinematic plant's is the report's step, MuJoCo's is identified from the
compiled MJCF and checked against fresh physics; the cache follows the model files; CEC
keeps the swept path clear; CEC and GPI in MuJoCo under noise do not collide."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tracking.controllers import make_controller
from tracking.experiments.run import run
from tracking.plants import make_simulator
from tracking.plants.identify import (
    error_figures,
    excitation,
    identification_scenario,
    identified,
    plant_fingerprint,
    record,
)
from tracking.plants.mujoco_plant import plant_scenario
from tracking.plants.mujoco_sim import MujocoSimulator
from tracking.plants.prediction import ArcModel, EulerModel
from tracking.plants.world import MODELS_DIR
from tracking.problem.scenario import load_scenario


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
def mujoco_ident():
    return identified(quiet=True)


def test_identified_model_predicts_fresh_mujoco_rollouts(mujoco_ident):
    """The physics is the oracle: excitation the fit never saw (another seed), reversals
    and corner steps included."""
    sim = MujocoSimulator(plant_scenario(identification_scenario()), noise=False)
    rng = np.random.default_rng(2024)
    lo, hi = sim.scenario.robot.u_min, sim.scenario.robot.u_max
    data = record(sim, excitation(rng, 200, lo, hi), 0)
    reversals = np.abs(data.u[:, 1] - data.u_prev[:, 1]) > 1.0
    assert reversals.sum() >= 10  # the data does hold sharp ω reversals
    figs = error_figures(mujoco_ident.model, data, sim.scenario.dt)
    assert figs["one_step_position_rms_m"] <= 0.005
    assert figs["one_step_heading_rms_rad"] <= 0.005
    euler = error_figures(EulerModel(), data, sim.scenario.dt)
    assert euler["one_step_position_rms_m"] > 5 * figs["one_step_position_rms_m"]
    assert euler["horizon_heading_rms_rad"] > 3 * figs["horizon_heading_rms_rad"]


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
def test_mujoco_controllers_do_not_collide_under_noise(controller, mujoco_ident):
    sc = plant_scenario(load_scenario("lissajous"))
    sim = make_simulator("mujoco", sc, noise=True)
    ctrl = make_controller(controller)
    for seed in (0, 1):
        res = run(sim.scenario, sim, ctrl, seed=seed)
        assert res.metrics["collisions"] == 0, (controller, seed)
        assert res.metrics["min_clearance"] > 0.0
        assert res.controller_info.get("model", {"name": "identified"})["name"] == "identified"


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
