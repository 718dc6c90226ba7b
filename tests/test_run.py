"""The run loop with the kinematic simulator and the baseline: the course's figures."""

import numpy as np
import pytest

from tracking.controllers import make_controller
from tracking.experiments.run import run
from tracking.plants import make_simulator
from tracking.problem.scenario import load_scenario


def _run(noise=False, seed=0, scenario="lissajous"):
    sc = load_scenario(scenario)
    return run(sc, make_simulator("kinematic", sc, noise=noise), make_controller("baseline"),
               seed=seed)


def test_baseline_reproduces_the_course_figures_without_noise():
    m = _run().metrics
    assert m["tracking_error"] == pytest.approx(278.2, rel=0.01)
    assert m["seed_error"] == pytest.approx(192.8, rel=0.01)


def test_result_arrays_have_the_documented_shapes():
    r = _run()
    assert r.states.shape == (241, 3) and r.refs.shape == (241, 3)
    assert r.controls.shape == (240, 2) and r.step_times_s.shape == (240,)
    np.testing.assert_allclose(r.states[0], [1.5, 0.0, np.pi / 2])
    assert np.all(r.controls[:, 0] >= 0) and np.all(np.abs(r.controls[:, 1]) <= 1)


def test_states_keep_headings_wrapped():
    r = _run(noise=True)
    assert np.all(r.states[:, 2] >= -np.pi) and np.all(r.states[:, 2] < np.pi)


def test_same_seed_same_run_bit_for_bit_and_other_seeds_differ():
    a, b, c = _run(noise=True, seed=3), _run(noise=True, seed=3), _run(noise=True, seed=4)
    np.testing.assert_array_equal(a.states, b.states)
    strip = lambda m: {k: v for k, v in m.items() if k != "step_time_ms"}  # noqa: E731
    assert strip(a.metrics) == strip(b.metrics)
    assert strip(a.metrics) != strip(c.metrics)


def test_noise_has_the_scenarios_standard_deviation():
    sc = load_scenario("lissajous")
    sim = make_simulator("kinematic", sc, noise=True)
    sim.reset(7)
    steps = np.array([sim.step(np.zeros(2)) for _ in range(4000)])
    inc = np.diff(np.vstack([sc.robot.start, steps]), axis=0)
    np.testing.assert_allclose(inc.std(axis=0), sc.noise.sigma, rtol=0.05)
    standard_error = np.array(sc.noise.sigma) / np.sqrt(len(inc))
    assert np.all(np.abs(inc.mean(axis=0)) < 4 * standard_error)


def test_kinematic_collisions_are_steps_with_negative_clearance():
    r = _run()
    clear = r.scenario.arena.clearance(r.states[1:, :2])
    np.testing.assert_array_equal(r.collided, clear < 0)
    assert r.metrics["collisions"] == int(np.sum(clear < 0)) > 0  # the baseline hits C1 and C2


def test_a_controller_returning_garbage_is_caught():
    from tracking.controllers.base import Controller

    class Broken(Controller):
        name = "broken"

        def act(self, k, state):
            return np.array([np.nan, 0.0])

    sc = load_scenario("lissajous")
    with pytest.raises(RuntimeError, match="not a finite control"):
        run(sc, make_simulator("kinematic", sc), Broken())


def test_summary_reads_like_the_report():
    text = _run().summary()
    for words in ("Total time", "Average iteration time", "tracking_error", "seed_error",
                  "collisions"):
        assert words in text


def test_a_simulator_built_for_another_scenario_is_refused():
    a, b = load_scenario("lissajous"), load_scenario("circle")
    with pytest.raises(ValueError, match="built for scenario 'circle'"):
        run(a, make_simulator("kinematic", b), make_controller("baseline"))


def test_the_plants_scenario_is_an_explicit_step_run_does_not_swap_it():
    from tracking.plants import plant_scenario
    from tracking.plants.mujoco_sim import MujocoSimulator

    sc = load_scenario("lissajous", {"time.duration": 2.0})
    assert plant_scenario("kinematic", sc) is sc
    plant = plant_scenario("mujoco", sc)
    assert plant.robot.radius == pytest.approx(0.1) and sc.robot.radius == 0.0
    with pytest.raises(ValueError, match="plant_scenario"):
        MujocoSimulator(sc)
    sim = MujocoSimulator(plant, noise=False)
    with pytest.raises(ValueError, match="robot.radius differs"):
        run(sc, sim, make_controller("baseline"))
    result = run(plant, sim, make_controller("baseline"))
    assert result.scenario is plant and result.to_json()["robot_radius"] == plant.robot.radius


def test_one_plant_module_steps_the_simulator_and_the_suite():
    import inspect

    from tracking.interfaces import suite
    from tracking.interfaces.suite import adapter, diffdrive
    from tracking.plants import mujoco_sim, plant_scenario
    from tracking.plants.mujoco_plant import MujocoPlant

    env = suite.load("diffdrive", "circle")
    sim = mujoco_sim.MujocoSimulator(plant_scenario("mujoco", load_scenario("circle")))
    assert isinstance(env.physics.plant(), MujocoPlant) and isinstance(sim.plant, MujocoPlant)
    for module in (mujoco_sim, diffdrive, adapter):  # no second copy of the step or the loop
        source = inspect.getsource(module)
        assert "mj_step" not in source and "mj_forward" not in source, module.__name__
        assert "controller.act" not in source, module.__name__
