"""The wheel-speed mapper: geometry from the model, exact round trip, curvature-keeping
saturation."""

import numpy as np
import pytest

from tracking.plants._mujoco import mujoco
from tracking.plants.wheels import WheelGeometry
from tracking.plants.world import build_model, build_spec
from tracking.problem.scenario import load_scenario


@pytest.fixture(scope="module")
def model():
    return build_model(load_scenario("lissajous"))


@pytest.fixture(scope="module")
def wheels(model):
    return WheelGeometry.from_model(model)


def test_geometry_is_read_from_the_compiled_model(model, wheels):
    assert wheels.radius == pytest.approx(model.geom("left_wheel_collision").size[0])
    left = model.body("left_wheel").pos
    right = model.body("right_wheel").pos
    assert wheels.track == pytest.approx(np.linalg.norm(left - right))
    assert wheels.left_range == tuple(model.actuator("left_motor").ctrlrange)


def test_geometry_follows_an_edited_model():
    spec = build_spec(load_scenario("lissajous"))
    for side in ("left", "right"):
        spec.geom(f"{side}_wheel_collision").size = [0.05, 0, 0]
        body = spec.body(f"{side}_wheel")
        body.pos = [0.0, 1.5 * body.pos[1], 0.0]
    base = WheelGeometry.from_model(build_model(load_scenario("lissajous")))
    edited = WheelGeometry.from_model(spec.compile())
    assert edited.radius == pytest.approx(0.05)
    assert edited.track == pytest.approx(1.5 * base.track)


def test_round_trip_is_exact(wheels):
    rng = np.random.default_rng(0)
    twist = np.column_stack([rng.uniform(0, 1, 500), rng.uniform(-1, 1, 500)])
    back = wheels.body_twist(wheels.wheel_speeds(twist[:, 0], twist[:, 1]))
    np.testing.assert_allclose(back, twist, rtol=0, atol=1e-12)
    speeds = rng.uniform(-30, 30, (500, 2))
    v, w = wheels.body_twist(speeds).T
    np.testing.assert_allclose(wheels.wheel_speeds(v, w), speeds, rtol=0, atol=1e-12)


def test_commands_within_range_are_not_changed(wheels):
    assert np.all(np.abs(wheels.wheel_speeds(1.0, 1.0)) <= wheels.right_range[1])
    np.testing.assert_array_equal(wheels.command(1.0, 1.0), wheels.wheel_speeds(1.0, 1.0))


def test_saturation_keeps_the_curvature(wheels):
    for v, w in [(3.0, 2.0), (2.0, -5.0), (0.0, 40.0), (5.0, 0.0)]:
        raw = wheels.wheel_speeds(v, w)
        cmd = wheels.command(v, w)
        lo, hi = wheels.left_range
        assert np.all(cmd >= lo - 1e-12) and np.all(cmd <= hi + 1e-12)
        assert np.max(np.abs(cmd)) == pytest.approx(hi)  # one wheel at its limit
        v2, w2 = wheels.body_twist(cmd)
        if v != 0:
            assert w2 / v2 == pytest.approx(w / v)  # same curvature
        np.testing.assert_allclose(cmd / np.linalg.norm(cmd), raw / np.linalg.norm(raw))


def test_saturation_is_batched(wheels):
    v = np.array([0.5, 3.0])
    w = np.array([0.0, 3.0])
    cmd = wheels.command(v, w)
    assert cmd.shape == (2, 2)
    np.testing.assert_array_equal(cmd[0], wheels.wheel_speeds(0.5, 0.0))
    assert np.max(np.abs(cmd[1])) == pytest.approx(wheels.right_range[1])


def test_mapper_drives_the_model_actuators(model, wheels):
    data = mujoco.MjData(model)
    data.ctrl[:] = wheels.command(0.5, 0.2)
    assert np.all(np.abs(data.ctrl) < model.actuator_ctrlrange[:, 1])


def _steady_twist(model, command, seconds=3.0):
    """Hold ``command`` (wheel speeds) on the compiled model from rest in open space and
    return the chassis's measured (forward speed, yaw rate), averaged over the last
    second."""
    from tracking.plants.world import BASE_JOINT

    data = mujoco.MjData(model)
    data.ctrl[:] = command
    dof = int(model.jnt_dofadr[model.joint(BASE_JOINT).id])
    base = model.body("base").id
    steps = int(round(seconds / model.opt.timestep))
    tail = int(round(1.0 / model.opt.timestep))
    samples = []
    for n in range(steps):
        mujoco.mj_step(model, data)
        if n >= steps - tail:
            rot = data.xmat[base].reshape(3, 3)
            forward = float(rot[:, 0] @ data.qvel[dof:dof + 3])  # world velocity, heading x
            yaw = float((rot @ data.qvel[dof + 3:dof + 6])[2])  # body-frame ω to world z
            samples.append((forward, yaw))
    return np.mean(samples, axis=0)


@pytest.mark.parametrize("v, w", [(0.5, 0.0), (0.4, 0.6), (0.3, -0.8), (0.8, 0.3)])
def test_stepping_the_model_with_the_mapped_command_gives_the_twist(v, w):
    # open space, so the robot drives its arc without touching anything
    sc = load_scenario("lissajous", {"robot.start": [0.0, 0.0, 0.0], "arena.obstacles": [],
                                     "arena.bounds": [-20.0, 20.0, -20.0, 20.0]})
    model = build_model(sc)
    wheels = WheelGeometry.from_model(model)
    forward, yaw = _steady_twist(model, wheels.command(v, w))
    assert forward == pytest.approx(v, abs=0.02)
    assert yaw == pytest.approx(w, abs=0.03)


def test_a_saturated_command_drives_the_commanded_curvature():
    sc = load_scenario("lissajous", {"robot.start": [0.0, 0.0, 0.0], "arena.obstacles": [],
                                     "arena.bounds": [-30.0, 30.0, -30.0, 30.0]})
    model = build_model(sc)
    wheels = WheelGeometry.from_model(model)
    v, w = 3.0, 2.0  # beyond the wheels' speed limits
    forward, yaw = _steady_twist(model, wheels.command(v, w))
    assert forward < v  # slowed down ...
    assert yaw / forward == pytest.approx(w / v, rel=0.05)  # ... along the same arc
