"""The dm_control task suite: the invariants of dm_control's suite_test.py over every task,
the physics being the MuJoCo simulator's, the task's readings, and the controller adapter."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from dm_control.rl import control

from tracking.controllers import make_controller
from tracking.core.errors import OptionError, ScenarioError
from tracking.experiments.run import run
from tracking.interfaces import suite
from tracking.interfaces.suite import diffdrive
from tracking.plants import plant_scenario
from tracking.plants.mujoco_sim import MujocoSimulator
from tracking.plants.world import WALL_NAMES, obstacle_name
from tracking.problem.dynamics import stage_cost
from tracking.problem.scenario import load_scenario

TASKS = [pytest.param(d, t, id=f"{d}/{t}") for d, t in suite.ALL_TASKS]
ROOT = Path(__file__).resolve().parent.parent


def uniform_random_policy(action_spec, seed=None):
    rng = np.random.RandomState(seed)
    return lambda time_step: rng.uniform(action_spec.minimum, action_spec.maximum)


def step_environment(env, policy, num_episodes=3, max_steps_per_episode=10):
    for _ in range(num_episodes):
        time_step = env.reset()
        yield time_step
        for _ in range(max_steps_per_episode):
            time_step = env.step(policy(time_step))
            yield time_step
            if time_step.last():
                break


def make_trajectory(domain, task, seed, **kwargs):
    env = suite.load(domain, task, task_kwargs={"random": seed})
    return step_environment(env, uniform_random_policy(env.action_spec(), seed), **kwargs)


# --------------------------------------------------------------- the registry


def test_all_tasks_lists_every_task_of_every_domain_and_the_required_ones():
    assert len(suite.ALL_TASKS) == sum(len(t) for t in suite.TASKS_BY_DOMAIN.values())
    names = set(suite.TASKS_BY_DOMAIN["diffdrive"])
    assert {"lissajous", "lissajous_noisy", "circle", "circle_noisy", "scenario"} <= names
    assert suite.BENCHMARKING and set(suite.BENCHMARKING) <= set(suite.ALL_TASKS)
    assert set(suite.EXTRA) == set(suite.ALL_TASKS) - set(suite.BENCHMARKING)


def test_unknown_domain_or_task_is_a_value_error():
    with pytest.raises(ValueError, match="Domain 'cartpole'"):
        suite.load("cartpole", "balance")
    with pytest.raises(ValueError, match="'swingup' does not exist"):
        suite.load("diffdrive", "swingup")


# --------------------------------------------------------------- every task (suite_test.py)


@pytest.mark.parametrize("domain, task", TASKS)
def test_components_have_names(domain, task):
    model = suite.load(domain, task).physics.model
    for object_type, size_field in [
        ("body", "nbody"), ("joint", "njnt"), ("geom", "ngeom"), ("site", "nsite"),
        ("camera", "ncam"), ("light", "nlight"), ("mesh", "nmesh"), ("hfield", "nhfield"),
        ("texture", "ntex"), ("material", "nmat"), ("equality", "neq"),
        ("tendon", "ntendon"), ("actuator", "nu"), ("sensor", "nsensor"),
        ("numeric", "nnumeric"), ("text", "ntext"), ("tuple", "ntuple"),
    ]:
        for idx in range(getattr(model, size_field)):
            assert model.id2name(idx, object_type) != "", (object_type, idx)


def camera_view(physics, camera, height=240, width=320):
    """The geoms a camera sees (by name) and the (row, col) pixels of the robot's geoms."""
    model = physics.model
    seg = physics.render(height=height, width=width, camera_id=camera, segmentation=True)
    ids = np.where(seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM, seg[..., 0], -1)
    base = model.name2id("base", "body")
    robot = [g for g in range(model.ngeom) if model.body_rootid[model.geom_bodyid[g]] == base]
    seen = {model.id2name(int(g), "geom") for g in np.unique(ids[ids >= 0])}
    return seen, np.argwhere(np.isin(ids, robot))


@pytest.mark.parametrize("domain, task", TASKS)
def test_the_cameras_top_overview_and_follow_show_the_arena_and_the_robot(domain, task):
    env = suite.load(domain, task, task_kwargs={"random": 0})
    env.reset()
    physics, model = env.physics, env.physics.model
    assert [model.id2name(i, "camera") for i in range(model.ncam)] == ["top", "overview",
                                                                       "follow"]
    obstacles = env.task.scenario.arena.obstacles
    arena = {*WALL_NAMES, *(obstacle_name(i) for i in range(len(obstacles)))}
    height, width = 240, 320
    # top: straight down over the arena's centre, every wall and obstacle in view, the
    # robot where its pose projects (a pinhole of the camera's fovy at the camera's height)
    top, robot = camera_view(physics, "top", height, width)
    assert arena <= top and len(robot) > 0
    np.testing.assert_allclose(physics.named.data.cam_xmat["top"], [1, 0, 0, 0, 1, 0, 0, 0, 1],
                               atol=1e-12)
    cx, cy, cz = physics.named.data.cam_xpos["top"]
    xmin, xmax, ymin, ymax = env.task.scenario.arena.bounds
    assert (cx, cy) == pytest.approx(((xmin + xmax) / 2, (ymin + ymax) / 2))
    focal = (height / 2) / math.tan(math.radians(model.cam_fovy[0]) / 2)
    x, y, _ = physics.pose()
    np.testing.assert_allclose(robot.mean(axis=0), [height / 2 - (y - cy) * focal / cz,
                                                    width / 2 + (x - cx) * focal / cz], atol=2.0)
    # overview: the whole arena and the robot, from the side
    overview, robot = camera_view(physics, "overview", height, width)
    assert arena <= overview and len(robot) > 0
    # follow: the robot, large and near the middle of the frame
    _, robot = camera_view(physics, "follow", height, width)
    assert len(robot) > 0.002 * height * width
    assert np.all(np.abs(robot.mean(axis=0) - [height / 2, width / 2]) < [height / 8, width / 8])


@pytest.mark.parametrize("domain, task", TASKS)
def test_task_conforms_to_spec(domain, task):
    env = suite.load(domain, task)
    observation_spec = env.observation_spec()
    action_spec = env.action_spec()
    if (domain, task) in suite.BENCHMARKING:
        assert action_spec.minimum.tolist() == [-1.0, -1.0]
        assert action_spec.maximum.tolist() == [1.0, 1.0]
    else:
        robot = env.task.scenario.robot
        assert action_spec.minimum.tolist() == [robot.v_range[0], robot.w_range[0]]
        assert action_spec.maximum.tolist() == [robot.v_range[1], robot.w_range[1]]
    for time_step in step_environment(env, uniform_random_policy(action_spec)):
        obs = dict(time_step.observation)
        for name, spec in observation_spec.items():
            arr = obs.pop(name)
            assert arr.shape == spec.shape and arr.dtype == spec.dtype == np.float64, name
            assert np.all(np.isfinite(arr)), name
        assert not obs, f"observations not in the spec: {list(obs)}"
        if time_step.first():
            assert time_step.reward is None and time_step.discount is None
        else:
            assert isinstance(time_step.reward, float) and 0.0 <= time_step.reward <= 1.0
            assert isinstance(time_step.discount, float) and 0.0 <= time_step.discount <= 1.0


@pytest.mark.parametrize("domain, task", TASKS)
def test_environment_is_deterministic(domain, task):
    first = list(make_trajectory(domain, task, seed=0))
    second = list(make_trajectory(domain, task, seed=0))
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        assert a.step_type == b.step_type and a.reward == b.reward and a.discount == b.discount
        for key in a.observation:
            np.testing.assert_array_equal(a.observation[key], b.observation[key], err_msg=key)


@pytest.mark.parametrize("domain, task", TASKS)
def test_two_resets_with_random_starts_differ_and_start_clear(domain, task):
    env = suite.load(domain, task, task_kwargs={"random": 42, "random_start": True})
    starts = [env.reset().observation for _ in range(2)]
    assert not all(np.array_equal(starts[0][k], starts[1][k]) for k in starts[0])
    footprint = env.physics.footprint_radius()
    assert env.physics.clearance(footprint) >= diffdrive.START_CLEARANCE - 1e-12
    start = np.array(env.task.scenario.robot.start)
    assert np.hypot(*(env.physics.pose()[:2] - start[:2])) <= diffdrive.START_POSITION_SPREAD


@pytest.mark.parametrize("domain, task", TASKS)
def test_task_supports_flat_observation(domain, task):
    env = suite.load(domain, task, environment_kwargs={"flat_observation": True})
    assert set(env.observation_spec()) == {control.FLAT_OBSERVATION_KEY}
    size = sum(v.size for v in suite.load(domain, task).reset().observation.values())
    assert env.reset().observation[control.FLAT_OBSERVATION_KEY].shape == (size,)


@pytest.mark.parametrize("domain, task", TASKS)
def test_observation_arrays_dont_share_memory(domain, task):
    env = suite.load(domain, task)
    first = env.reset()
    second = env.step(np.zeros(env.action_spec().shape))
    for name, array in first.observation.items():
        assert not np.may_share_memory(array, second.observation[name]), name


@pytest.mark.parametrize("domain, task", TASKS)
def test_episode_is_the_scenario_duration_in_steps_of_dt(domain, task):
    env = suite.load(domain, task)
    scenario = env.task.scenario
    assert env.control_timestep() == pytest.approx(scenario.dt, abs=1e-12)
    ts, steps = env.reset(), 0
    while not ts.last():
        ts = env.step(np.zeros(2))
        steps += 1
    assert steps == scenario.steps
    assert env.task.step_index == scenario.steps
    assert ts.discount == 1.0


# --------------------------------------------------------------- the same plant as --sim mujoco


@pytest.mark.parametrize("task, noise", [("lissajous", False), ("lissajous_noisy", True)])
def test_suite_and_mujoco_simulator_give_the_same_trajectory_bit_for_bit(task, noise):
    env = suite.load("diffdrive", task, task_kwargs={"random": 4, "random_start": False})
    sim = MujocoSimulator(plant_scenario("mujoco", load_scenario("lissajous")), noise=noise)
    env.reset()
    a, b, hits_a, hits_b = [sim.reset(4)], [env.physics.pose()], [], []
    for k in range(80):  # drives into the obstacle C2: contacts counted alike too
        u = np.array([0.9, math.sin(k / 7)])
        a.append(sim.step(u))
        hits_a.append(sim.contact_substeps)
        env.step(u)
        b.append(env.physics.pose())
        hits_b.append(env.task.contact_substeps)
    np.testing.assert_array_equal(np.array(a), np.array(b))
    assert hits_a == hits_b and sum(hits_b) > 0


def test_noise_stream_continues_across_episodes_and_follows_the_seed():
    def episode_ends(seed, episodes=2):
        env = suite.load("diffdrive", "circle_noisy", task_kwargs={"random": seed})
        ends = []
        for _ in range(episodes):
            env.reset()
            for _ in range(5):
                env.step(np.array([0.3, 0.2]))
            ends.append(env.physics.pose())
        return ends

    first, second = episode_ends(1)
    assert not np.array_equal(first, second)
    assert not np.array_equal(first, episode_ends(2)[0])


def noisy_observations(env, episodes=2, steps=4):
    out = []
    for _ in range(episodes):
        out.append(env.reset().observation)
        for k in range(steps):
            out.append(env.step(np.array([0.4, 0.3 if k % 2 else -0.2])).observation)
    return {key: np.stack([o[key] for o in out]) for key in out[0]}


@pytest.mark.parametrize("random", [7, "RandomState(7)"])
def test_two_envs_loaded_with_the_same_random_give_the_same_noisy_observations(random):
    def make():
        seed = np.random.RandomState(7) if random == "RandomState(7)" else random
        return suite.load("diffdrive", "lissajous_noisy", task_kwargs={"random": seed})

    a, b = noisy_observations(make()), noisy_observations(make())
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_the_noise_comes_from_the_tasks_random():
    """dm_control's convention: a task whose ``random`` is put in the same state before a
    reset repeats the noisy episode (shimmy's reset(seed) does that)."""
    env = suite.load("diffdrive", "circle_noisy", task_kwargs={"random": 1,
                                                               "random_start": False})

    def episode(random):
        env.task._random = random
        return noisy_observations(env, episodes=1)["pose"]

    first, again = episode(np.random.RandomState(9)), episode(np.random.RandomState(9))
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, episode(np.random.RandomState(10)))


def test_each_episodes_noise_seed_replays_it_on_the_mujoco_simulator():
    env = suite.load("diffdrive", "lissajous_noisy", task_kwargs={"random": 4,
                                                                  "random_start": False})
    sim = MujocoSimulator(env.task.scenario, noise=True)
    seeds = []
    for _ in range(2):
        env.reset()
        seeds.append(env.task.noise_seed)
        a, b = [sim.reset(env.task.noise_seed)], [env.physics.pose()]
        for k in range(6):
            u = np.array([0.6, math.sin(k / 3)])
            a.append(sim.step(u))
            env.step(u)
            b.append(env.physics.pose())
        np.testing.assert_array_equal(np.array(a), np.array(b))
    assert seeds[0] == 4 and seeds[1] != 4  # the first episode is `tracking run --seed 4`'s


def test_noise_free_task_does_not_depend_on_the_seed():
    def end(seed):
        env = suite.load("diffdrive", "circle", task_kwargs={"random": seed,
                                                              "random_start": False})
        env.reset()
        for _ in range(5):
            env.step(np.array([0.3, 0.2]))
        return env.physics.pose()

    np.testing.assert_array_equal(end(1), end(2))


def test_physics_arena_is_the_scenario_arena_read_back_from_the_model():
    scenario = load_scenario("lissajous", {"arena.obstacles": [[0.5, -1.0, 0.3],
                                                               [-1.5, 1.5, 0.4]],
                                           "arena.bounds": [-2.0, 4.0, -3.0, 2.5]})
    env = suite.load("diffdrive", "scenario", task_kwargs={"scenario": scenario})
    arena = env.physics.arena()
    np.testing.assert_allclose(arena.bounds, scenario.arena.bounds, atol=1e-12)
    np.testing.assert_allclose(arena.obstacles, scenario.arena.obstacles, atol=1e-12)


# --------------------------------------------------------------- the task's readings


def at_pose(pose, task="lissajous", **kwargs):
    env = suite.load("diffdrive", task, task_kwargs=kwargs)
    env.reset()
    with env.physics.reset_context():
        env.physics.set_pose(pose)
    return env


def test_observations_are_in_the_robot_frame():
    env = at_pose([0.0, 0.0, math.pi / 2])  # facing +y: robot x = world y, robot y = -world x
    obs = env.task.get_observation(env.physics)
    np.testing.assert_allclose(obs["pose"], [0.0, 0.0, 0.0, 1.0], atol=1e-12)
    ref = env.task.scenario.reference.sample([0, 1])  # r_0 = (2, 0), α_0 = π/2
    np.testing.assert_allclose(obs["error"][:2], [0.0, 2.0], atol=1e-12)  # p - r = (-2, 0)
    np.testing.assert_allclose(obs["error"][2:], [math.cos(math.pi / 2 - ref[0, 2]),
                                                  math.sin(math.pi / 2 - ref[0, 2])], atol=1e-12)
    np.testing.assert_allclose(obs["preview"][0, :2], [ref[1, 1], -ref[1, 0]], atol=1e-12)
    assert obs["preview"].shape == (diffdrive.PREVIEW_STEPS, 4)
    # walls xmin, xmax, ymin, ymax at ±3: left, right, behind, ahead
    np.testing.assert_allclose(obs["walls"], [[0, 3], [0, -3], [-3, 0], [3, 0]], atol=1e-12)
    # obstacle C2 (1, 2, r 0.5) is the nearest: rim at (1, 2)(1 - 0.5/√5) in the world
    rim = np.array([1.0, 2.0]) * (1.0 - 0.5 / math.sqrt(5.0))
    np.testing.assert_allclose(obs["obstacles"][0], [rim[1], -rim[0]], atol=1e-12)
    assert obs["obstacles"].shape == (2, 2)


def test_reward_is_one_on_the_reference_and_falls_with_the_error():
    ref = load_scenario("lissajous").reference.sample([0])[0]
    on = at_pose(ref)
    assert on.task.tracking_error(on.physics) == pytest.approx(0.0, abs=1e-12)
    assert on.task.get_reward(on.physics) == 1.0
    off = at_pose(ref + np.array([0.0, diffdrive.REWARD_BOUND + diffdrive.REWARD_MARGIN, 0.0]))
    assert off.task.get_reward(off.physics) == pytest.approx(0.1)


def test_collision_step_gets_zero_reward_and_is_flagged():
    env = at_pose([0.2, 2.0, 0.0])  # 0.3 m from the rim of C2, facing it
    rewards, flags = [], []
    for _ in range(3):
        ts = env.step(np.array([1.0, 0.0]))
        rewards.append(ts.reward)
        flags.append(env.task.collided)
    assert flags[-1] and env.task.contact_substeps > 0
    assert all(r == 0.0 for r, f in zip(rewards, flags, strict=True) if f)


def test_stage_costs_are_the_models_and_sum_to_the_run_cost():
    env = suite.load("diffdrive", "circle_noisy", task_kwargs={"random": 3, "time_limit": 10.0})
    result = suite.rollout(env, make_controller("baseline"))
    sc = result.scenario
    gamma = sc.cost.gamma
    assert result.steps == 20
    assert np.sum(gamma ** np.arange(result.steps) * result.stage_costs) == pytest.approx(
        result.metrics["cost"], rel=1e-12)
    e0 = np.array([*(result.states[0, :2] - result.refs[0, :2]),
                   result.states[0, 2] - result.refs[0, 2]])
    assert result.stage_costs[0] == pytest.approx(float(stage_cost(
        e0, result.controls[0], sc.cost.Q_matrix, sc.cost.q, sc.cost.R_matrix)))


def test_normalised_actions_map_affinely_onto_the_ranges_and_are_clipped():
    env = suite.load("diffdrive", "lissajous_normalised")
    task = env.task
    robot = task.scenario.robot
    np.testing.assert_allclose(task.control_from_action([-1, -1]), robot.u_min)
    np.testing.assert_allclose(task.control_from_action([1, 1]), robot.u_max)
    np.testing.assert_allclose(task.control_from_action([0, 0]), (robot.u_min + robot.u_max) / 2)
    np.testing.assert_allclose(task.control_from_action([5, -7]), [robot.u_max[0],
                                                                   robot.u_min[1]])
    u = np.array([0.37, -0.61])
    np.testing.assert_allclose(task.control_from_action(task.action_from_control(u)), u,
                               atol=1e-15)
    env.reset()
    env.step([3.0, 0.0])
    np.testing.assert_array_equal(task.control, [robot.u_max[0], 0.0])
    with pytest.raises(ValueError, match="2 finite numbers"):
        env.step([np.nan, 0.0])


def test_scenario_task_takes_a_file_with_overrides(write_scenario):
    path = write_scenario('name = "three"\n[arena]\nobstacles = [[-2.0, -2.0, 0.5], '
                          '[1.0, 2.0, 0.5], [0.0, -2.5, 0.2]]\n')
    env = suite.load("diffdrive", "scenario", task_kwargs={
        "scenario": str(path), "overrides": {"time.duration": 5.0}, "obstacle_count": 3,
        "preview_steps": 4, "noise": False})
    assert env.physics.model.name2id("obstacle_3", "geom") >= 0
    obs = env.reset().observation
    assert obs["obstacles"].shape == (3, 2) and obs["preview"].shape == (4, 4)
    steps = 0
    while not env.step(np.zeros(2)).last():
        steps += 1
    assert steps + 1 == 10 and not env.task.noise


def test_bad_task_options_are_option_errors():
    with pytest.raises(OptionError, match="preview_steps"):
        suite.load("diffdrive", "circle", task_kwargs={"preview_steps": 0})
    with pytest.raises(OptionError, match="control_timestep"):
        suite.load("diffdrive", "circle", environment_kwargs={"control_timestep": 0.1})
    with pytest.raises(OptionError, match="time.dt"):
        suite.load("diffdrive", "scenario", task_kwargs={"overrides": {"time.dt": 0.0123,
                                                                       "time.duration": 1.23}})
    with pytest.raises(ScenarioError, match="cost.gamma"):
        suite.load("diffdrive", "scenario", task_kwargs={"overrides": {"cost.gamma": 2.0}})


def test_visualize_reward_colours_the_robot_with_dm_controls_materials():
    ref = load_scenario("lissajous").reference.sample([0])[0]
    env = suite.load("diffdrive", "lissajous", task_kwargs={"random_start": False},
                     visualize_reward=True)
    rgba = env.physics.named.model.mat_rgba
    assert env.physics.named.model.geom_matid["chassis_visual"] == \
        env.physics.model.name2id("self", "material")
    env.reset()
    with env.physics.reset_context():
        env.physics.set_pose(ref)
    env.task.initialize_episode(env.physics)  # reward 1 at the reference: highlighted
    for name in ("self", "effector", "target"):
        np.testing.assert_allclose(rgba[name], rgba[name + "_highlight"])
    with env.physics.reset_context():
        env.physics.set_pose(ref + np.array([0.0, 2.5, 0.0]))
    env.task.initialize_episode(env.physics)  # reward ~0 far away: the default colour
    np.testing.assert_allclose(rgba["self"], rgba["self_default"], atol=1e-6)


def test_physics_renders_from_two_cameras():
    env = suite.load("diffdrive", "circle")
    env.reset()
    images = [env.physics.render(height=96, width=128, camera_id=c) for c in ("top", "overview")]
    for image in images:
        assert image.shape == (96, 128, 3) and image.std() > 5.0
    assert not np.array_equal(images[0], images[1])


# --------------------------------------------------------------- the controller adapter


@pytest.fixture(scope="module")
def gpi_policy(tmp_path_factory):
    """A small GPI policy of the default scenario as the MuJoCo plant sees it (the chassis
    footprint as robot radius), solved once for the module."""
    from tracking.controllers.gpi import solve_policy
    from tracking.controllers.gpi.options import GPIOptions
    from tracking.controllers.gpi.policy_file import save_policy

    options = GPIOptions(n_xy=15, xy_center_spacing=0.08, n_theta=12,
                         theta_center_spacing=0.3, n_v=5, n_w=7, cache=False)
    data, _, _ = solve_policy(plant_scenario("mujoco", load_scenario("lissajous")), options)
    path = tmp_path_factory.mktemp("gpi") / "small.npz"
    save_policy(path, data)
    return path


def controller_and_cli_sets(name, request):
    if name == "gpi":
        policy = str(request.getfixturevalue("gpi_policy"))
        return make_controller("gpi", {"policy": policy}), ["--policy", policy]
    return make_controller(name), []


@pytest.mark.parametrize("name", [
    "baseline", "gpi",
    "cec",
])
def test_rollout_on_lissajous_reaches_the_tracking_error_of_tracking_run(name, request, cli,
                                                                          tmp_path):
    controller, extra = controller_and_cli_sets(name, request)
    env = suite.load("diffdrive", "lissajous", task_kwargs={"random": 0, "random_start": False})
    result = suite.rollout(env, controller)
    out = tmp_path / "run.json"
    code, _, err = cli("run", "--sim", "mujoco", "--controller", name, "--no-noise",
                       "--seed", "0", "--quiet", "--json", out, *extra)
    assert code == 0, err
    expected = json.loads(out.read_text())["metrics"]["tracking_error"]
    assert result.steps == 240
    assert abs(result.metrics["tracking_error"] - expected) <= 0.10 * expected


def test_rollout_of_the_baseline_on_noisy_lissajous_is_the_run_loops_run():
    env = suite.load("diffdrive", "lissajous_noisy", task_kwargs={"random": 5,
                                                                  "random_start": False})
    result = suite.rollout(env, make_controller("baseline"))
    scenario = plant_scenario("mujoco", load_scenario("lissajous"))
    expected = run(scenario, MujocoSimulator(scenario, noise=True), make_controller("baseline"),
                   seed=5)
    np.testing.assert_array_equal(result.states, expected.states)
    np.testing.assert_array_equal(result.controls, expected.controls)
    for key, value in expected.metrics.items():
        if key != "step_time_ms":
            assert result.metrics[key] == value, key
    assert result.observations["pose"].shape == (241, 4)
    assert result.rewards.shape == result.stage_costs.shape == result.collided.shape == (240,)


def test_rollout_drives_normalised_tasks_through_the_action_mapping():
    env = suite.load("diffdrive", "circle_normalised",
                     task_kwargs={"time_limit": 15.0, "random": 0})  # a fixed random start
    result = suite.rollout(env, make_controller("baseline"))
    assert np.all(np.abs(result.actions) <= 1.0)
    np.testing.assert_allclose(result.controls, result.scenario.robot.u_min + 0.5 * (
        result.actions + 1.0) * (result.scenario.robot.u_max - result.scenario.robot.u_min))
    assert result.metrics["collisions"] == 0 and result.episode_return > 0.0


# --------------------------------------------------------------- video script and benchmark


def load_script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_suite_video_script_renders_an_mp4_from_the_physics(tmp_path, capsys):
    import imageio.v3 as iio

    out = tmp_path / "suite.mp4"
    script = load_script("suite_video")
    assert script.main(["--task", "circle_noisy", "--controller", "baseline", "--time-limit",
                        "2", "--width", "160", "--height", "120", "--fps", "10", "--speed",
                        "2", "--out", str(out)]) == 0
    frames = iio.imread(out)
    assert frames.shape == (11, 120, 160, 3)  # t = 0, 0.2, ..., 2.0 s
    assert "circle_noisy" in capsys.readouterr().out
    assert not np.array_equal(frames[0], frames[-1])


def test_bench_suite_prints_and_writes_its_figures(tmp_path, capsys):
    from tracking.interfaces.cli import main

    out = tmp_path / "bench.json"
    assert main(["bench", "suite", "--task", "circle", "--episodes", "1", "--json",
                 str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["steps_per_episode"] == 240 and figures["suite_steps_per_s"] > 0
    assert "control steps/s" in capsys.readouterr().out
