"""The MuJoCo plant: the model, the world built from the scenario, the response to
commands, the noise injection, collisions and reproducibility."""

import numpy as np
import pytest

from tracking.core.errors import OptionError
from tracking.plants import make_simulator, plant_scenario
from tracking.plants._mujoco import mujoco
from tracking.plants.mujoco_sim import MujocoOptions, MujocoSimulator
from tracking.plants.world import (
    OBSTACLE_HEIGHT,
    WALL_NAMES,
    WorldGeoms,
    build_model,
    footprint_radius,
    obstacle_name,
)
from tracking.problem.scenario import load_scenario

OPEN = {"robot.start": [-1.0, -1.0, 0.0], "arena.obstacles": []}


def mujoco_scenario(name, overrides=None):
    """A scenario as the MuJoCo plant sees it (the explicit step callers take)."""
    return plant_scenario("mujoco", load_scenario(name, overrides))


def test_random_wheel_commands_for_ten_seconds_leave_no_warning():
    model = build_model(load_scenario("lissajous", {"arena.obstacles": []}))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    lo, hi = model.actuator_ctrlrange.T
    for i in range(int(round(10.0 / model.opt.timestep))):
        if i % 20 == 0:
            data.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(model, data)
    assert data.warning.number.sum() == 0
    assert np.all(np.isfinite(data.qpos))


def test_model_uses_the_measured_contact_settings():
    model = build_model(load_scenario("lissajous"))
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for name in ("left_wheel_collision", "right_wheel_collision"):
        assert model.geom(name).type == mujoco.mjtGeom.mjGEOM_SPHERE
    assert model.geom("left_wheel_visual").contype == 0


CHAINED = [(0.5, 0.0), (0.5, 0.0), (1.0, -1.0), (1.0, 1.0), (0.2, 1.0), (0.0, 0.0),
           (0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (0.1, 0.0), (0.8, 0.5), (0.3, -0.8)]


def _within_five_percent(twist, cmd):
    cmd = np.asarray(cmd)
    return np.all(np.abs(twist - cmd) <= 0.05 * np.maximum(np.abs(cmd), 0.1))


@pytest.mark.parametrize("cmd", [(0.5, 0.0), (1.0, 1.0), (0.3, -0.8), (0.0, 1.0), (1.0, 0.0)])
def test_command_from_rest_is_reached_within_5_percent_in_one_step(cmd):
    sim = MujocoSimulator(mujoco_scenario("lissajous", OPEN), noise=False)
    sim.reset(0)
    sim.step(np.array(cmd))
    twist = sim.twist()
    assert _within_five_percent(twist, cmd), (cmd, twist)


def test_chained_commands_are_each_reached_within_5_percent():
    sim = MujocoSimulator(mujoco_scenario("lissajous", OPEN), noise=False)
    sim.reset(0)
    for cmd in CHAINED:
        sim.step(np.array(cmd))
        assert _within_five_percent(sim.twist(), cmd), (cmd, sim.twist())
    assert not sim.collided


def test_noise_injection_increments_have_zero_mean_and_sigma_spread():
    sc = mujoco_scenario("lissajous", {"robot.start": [0.0, 0.0, 0.0], "arena.obstacles": []})
    sim = MujocoSimulator(sc, noise=True)
    n = 600
    states = [sim.reset(3)]
    for _ in range(n):
        states.append(sim.step(np.zeros(2)))
    states = np.array(states)
    inc = np.diff(states, axis=0)
    inc[:, 2] = (inc[:, 2] + np.pi) % (2 * np.pi) - np.pi
    sigma = np.array(sc.noise.sigma)
    assert np.all(np.abs(inc.mean(axis=0)) < 4 * sigma / np.sqrt(n))
    np.testing.assert_allclose(inc.std(axis=0), sigma, rtol=0.10)


def test_noise_off_leaves_a_standing_robot_still():
    sim = MujocoSimulator(mujoco_scenario("lissajous", OPEN), noise=False)
    start = sim.reset(0)
    for _ in range(10):
        state = sim.step(np.zeros(2))
    np.testing.assert_allclose(state, start, atol=2e-3)


def test_one_seed_gives_one_run_bit_for_bit():
    sc = mujoco_scenario("lissajous")

    def trajectory(seed):
        sim = MujocoSimulator(sc, noise=True)
        out = [sim.reset(seed)]
        for k in range(30):
            out.append(sim.step(np.array([0.6, 0.5 * np.sin(k / 3)])))
        return np.array(out)

    a, b, c = trajectory(7), trajectory(7), trajectory(8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_reset_restarts_the_same_run():
    sim = MujocoSimulator(mujoco_scenario("lissajous"), noise=True)
    runs = []
    for _ in range(2):
        out = [sim.reset(1)]
        out += [sim.step(np.array([0.4, 0.2])) for _ in range(10)]
        runs.append(np.array(out))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_three_obstacles_become_three_cylinders_at_their_places():
    obstacles = [[-1.5, 1.0, 0.3], [0.5, -0.5, 0.4], [2.0, 2.0, 0.25]]
    model = build_model(load_scenario("lissajous", {"arena.obstacles": obstacles}))
    geoms = WorldGeoms.of(model)
    assert len(geoms.obstacles) == 3
    for i, (x, y, r) in enumerate(obstacles):
        g = model.geom(obstacle_name(i))
        assert g.type == mujoco.mjtGeom.mjGEOM_CYLINDER
        np.testing.assert_allclose(g.pos[:2], [x, y])
        assert g.pos[2] + g.size[1] == pytest.approx(OBSTACLE_HEIGHT)
        assert g.size[0] == pytest.approx(r)
    arena = [g for g in range(model.ngeom) if model.geom_bodyid[g] == 0]
    kinds = [model.geom_type[g] for g in arena]
    assert kinds.count(mujoco.mjtGeom.mjGEOM_CYLINDER) == 3  # no other cylinder in the arena


def test_walls_have_their_inner_faces_on_the_bounds():
    bounds = (-2.0, 3.0, -1.0, 4.0)
    model = build_model(load_scenario("lissajous", {"arena.bounds": list(bounds),
                                                   "arena.obstacles": [],
                                                   "reference.center": [0.5, 1.5],
                                                   "robot.start": [0.0, 0.0, 0.0]}))
    faces = []
    for name, axis, sign in zip(WALL_NAMES, (0, 0, 1, 1), (1, -1, 1, -1), strict=True):
        g = model.geom(name)
        faces.append(g.pos[axis] + sign * g.size[axis])
    np.testing.assert_allclose(faces, bounds, atol=1e-12)


def test_driving_straight_into_an_obstacle_counts_collisions():
    sc = mujoco_scenario("lissajous", {"robot.start": [0.0, 0.0, 0.0],
                                       "arena.obstacles": [[1.0, 0.0, 0.3]]})
    sim = MujocoSimulator(sc, noise=False)
    sim.reset(0)
    hits = []
    for _ in range(8):
        sim.step(np.array([0.5, 0.0]))
        hits.append(sim.collided)
    # 0.7 m to the obstacle's face minus the 0.1 m bumper: contact in step 3.
    assert not any(hits[:2])
    assert sum(hits) >= 4
    assert sim.pose()[0] < 1.0 - 0.3  # the cylinder stopped it


def test_a_free_path_counts_no_collision():
    sim = MujocoSimulator(mujoco_scenario("lissajous", OPEN), noise=False)
    sim.reset(0)
    for _ in range(8):
        sim.step(np.array([0.5, 0.0]))
        assert not sim.collided


def test_run_loop_counts_mujoco_collisions():
    from tracking.controllers import make_controller
    from tracking.experiments.run import run

    sc = mujoco_scenario("lissajous", {"robot.start": [0.0, 0.0, 0.0],
                                       "arena.obstacles": [[1.0, 0.0, 0.3]],
                                       "time.duration": 5.0})
    sim = make_simulator("mujoco", sc, noise=False)

    class Straight(type(make_controller("baseline"))):
        def act(self, k, state):
            return np.array([0.5, 0.0])

    result = run(sc, sim, Straight(), seed=0)
    assert result.metrics["collisions"] == int(result.collided.sum()) > 0


def test_footprint_radius_bounds_the_collision_geoms_and_is_small():
    model = build_model(load_scenario("lissajous"))
    r = footprint_radius(model)
    wheel = model.geom("left_wheel_collision")
    assert r >= abs(model.body("left_wheel").pos[1]) + wheel.size[0] - 1e-12
    assert 0.05 < r <= 0.1
    assert MujocoSimulator(mujoco_scenario("lissajous")).footprint_radius == r


def test_timestep_option_must_divide_the_control_period():
    with pytest.raises(OptionError, match="mujoco.timestep"):
        MujocoSimulator(mujoco_scenario("lissajous"), options=MujocoOptions(timestep=0.003))
    with pytest.raises(OptionError):
        make_simulator("mujoco", mujoco_scenario("lissajous"), options={"timestep": -1.0})
    sim = make_simulator("mujoco", mujoco_scenario("lissajous"), options={"timestep": 0.0025})
    assert sim.substeps == 200


def test_frame_hook_is_called_at_its_period():
    sim = MujocoSimulator(mujoco_scenario("lissajous", OPEN), noise=False)
    times = []
    sim.add_frame_hook(0.2, lambda s: times.append(s.data.time))
    sim.reset(0)
    for _ in range(4):
        sim.step(np.array([0.3, 0.0]))
    assert len(times) == 11  # t = 0, 0.2, ..., 2.0
    np.testing.assert_allclose(times, np.arange(11) * 0.2, atol=sim.model.opt.timestep)


def test_model_files_compile_on_their_own_and_the_world_round_trips_to_xml():
    from tracking.plants.world import MODELS_DIR, build_spec

    robot = mujoco.MjModel.from_xml_path(str(MODELS_DIR / "diffdrive.xml"))
    scene = mujoco.MjModel.from_xml_path(str(MODELS_DIR / "scene.xml"))
    assert robot.nu == scene.nu == 2
    for m in (robot, scene):  # every body, joint, geom, actuator and camera is named
        for kind, n in ((mujoco.mjtObj.mjOBJ_BODY, m.nbody), (mujoco.mjtObj.mjOBJ_JOINT, m.njnt),
                        (mujoco.mjtObj.mjOBJ_GEOM, m.ngeom),
                        (mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu), (mujoco.mjtObj.mjOBJ_CAMERA, m.ncam)):
            start = 1 if kind == mujoco.mjtObj.mjOBJ_BODY else 0  # the world body
            assert all(mujoco.mj_id2name(m, kind, i) for i in range(start, n))
    sc = load_scenario("lissajous")
    xml = build_spec(sc).to_xml()
    again = mujoco.MjModel.from_xml_string(xml)
    assert again.ngeom == build_model(sc).ngeom


def test_injected_noise_pushes_the_robot_up_to_a_wall_never_into_it():
    sim = MujocoSimulator(mujoco_scenario("lissajous", OPEN), noise=False)
    sim.reset(0)
    plant = sim.plant
    xmax = plant.arena.bounds[1]
    with_gap = xmax - plant.footprint_radius - 0.02  # the bumper 2 cm from the wall x = xmax
    plant.set_pose([with_gap, 0.0, 0.0])
    sim.plant.finish()
    sim.inject_pose_noise(np.array([0.1, 0.05, 0.3]))  # 10 cm towards the wall
    assert plant.clearance() == pytest.approx(0.0, abs=1e-6)  # stopped where it meets it
    x, y, th = sim.pose()
    assert x == pytest.approx(with_gap + 0.02, abs=1e-6) and y == pytest.approx(0.01, abs=1e-6)
    assert th == pytest.approx(0.3)  # the turn is free: the bumper is round
    sim.inject_pose_noise(np.array([-0.1, 0.0, 0.0]))  # away from the wall: all of it
    assert sim.pose()[0] == pytest.approx(with_gap + 0.02 - 0.1, abs=1e-9)
    plant.set_pose([xmax - plant.footprint_radius + 0.004, 0.0, 0.0])  # 4 mm into the wall
    sim.plant.finish()
    sim.inject_pose_noise(np.array([0.05, 0.0, 0.0]))
    assert plant.clearance() == pytest.approx(-0.004, abs=1e-6)  # no deeper


def test_noisy_full_speed_driving_clearance_and_contact_agree():
    """Every physics state of every step: the bumper's clearance (the footprint circle's,
    the metric's) and MuJoCo's contacts tell the same story, and no state is deep in the
    arena (only the soft contact's few millimetres)."""
    sc = mujoco_scenario("lissajous", {"noise.sigma": [0.05, 0.05, 0.1],
                                       "arena.bounds": [-1.5, 1.5, -1.5, 1.5],
                                       # a reference inside the small arena (it is not
                                       # tracked here: the commands are random)
                                       "reference.kind": "circle", "reference.radius": 1.0,
                                       "arena.obstacles": [[0.6, 0.6, 0.3]],
                                       "robot.start": [0.0, 0.0, 0.0]})
    sim = MujocoSimulator(sc, noise=True)
    states: list[float] = []
    sim.add_frame_hook(sim.model.opt.timestep, lambda s: states.append(s.plant.clearance()))
    sim.reset(3)
    rng = np.random.default_rng(0)
    collisions, worst = 0, 0.0
    for _ in range(150):
        states.clear()
        sim.step(np.array([1.0, rng.uniform(-1.0, 1.0)]))
        end = sim.plant.clearance()
        assert end == pytest.approx(float(sc.arena.clearance(sim.pose()[:2], sc.robot.radius)))
        counted = states[:-1] + [end]  # the last hook sees the state before the noise
        if min(counted) < -1e-3:
            assert sim.collided
        if sim.collided:
            assert min(counted) <= 1e-3
        collisions += sim.collided
        worst = min(worst, *counted)
    assert collisions > 20  # it drove into the walls and the obstacle often
    assert worst > -0.01


def test_injected_noise_stops_at_an_obstacle_on_its_path():
    sc = mujoco_scenario("lissajous", {"robot.start": [0.0, 0.0, 0.0],
                                       "arena.obstacles": [[1.0, 0.05, 0.3]]})
    sim = MujocoSimulator(sc, noise=False)
    sim.reset(0)
    plant = sim.plant
    sim.inject_pose_noise(np.array([0.9, 0.0, 0.0]))  # through the obstacle's side
    assert plant.clearance() == pytest.approx(0.0, abs=1e-6)
    x, y, _ = sim.pose()
    assert y == pytest.approx(0.0, abs=1e-9) and x < 1.0 - 0.3
    assert np.hypot(x - 1.0, y - 0.05) == pytest.approx(0.3 + plant.footprint_radius, abs=1e-6)
