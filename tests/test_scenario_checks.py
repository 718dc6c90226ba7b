"""Input checks users need (issue 11, item 6): a reference that leaves the arena is an
error; a start inside the walls' margin and obstacles covering the whole reference are
accepted with a one-line warning, printed and written to the result file. Issue 20, bug 7:
a reference far beyond the robot's speed or yaw rate, and an angle beyond ±MAX_ANGLE, are
one-line errors at stated bounds."""

import json
import math

import pytest

from tracking.core.errors import ScenarioError
from tracking.problem.reference import MAX_ANGLE
from tracking.problem.scenario import (
    MAX_SPEED_RATIO,
    MAX_TURN_RATIO,
    WALL_MARGIN,
    load_scenario,
    scenario_warnings,
)


def test_a_reference_leaving_the_arena_is_an_error_naming_where(cli):
    with pytest.raises(ScenarioError, match=r"reference: the reference leaves the arena .* at "
                       r"step 0 it is at \(3\.200, 0\.000\)"):
        load_scenario("lissajous", {"reference.A": 3.2})
    code, out, err = cli("run", "--set", "reference.A=3.2")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "leaves the arena" in err


def test_the_footprint_counts_when_the_reference_grazes_a_wall():
    load_scenario("circle", {"reference.radius": 2.95})
    with pytest.raises(ScenarioError, match="footprint radius 0.1 m included"):
        load_scenario("circle", {"reference.radius": 2.95, "robot.radius": 0.1,
                                 "robot.start": [0.0, 0.0, 0.0]})


def test_a_csv_reference_outside_the_walls_is_an_error(write_scenario):
    path = write_scenario('[reference]\nkind = "csv"\npath = "ref.csv"\n',
                          csv="t,x,y\n0,0,0\n10,4,0\n")
    with pytest.raises(ScenarioError, match=r"at step 16 it is at \(3\.200, 0\.000\)"):
        load_scenario(path)


def test_a_start_inside_the_walls_margin_is_a_one_line_warning(cli, tmp_path):
    sc = load_scenario("lissajous", {"robot.start": [2.9, 0.0, 0.0]})
    (line,) = scenario_warnings(sc)
    assert "robot.start [2.9, 0.0] is 0.100 m from a wall" in line
    assert scenario_warnings(load_scenario("lissajous")) == []
    out = tmp_path / "r.json"
    code, _, err = cli("run", "--set", "robot.start=[2.9,0,0]", "--quiet", "--json", out)
    assert code == 0
    assert err.count("\n") == 1 and err.startswith("tracking run: warning:")
    assert json.loads(out.read_text())["warnings"] == [line]
    assert WALL_MARGIN > 0


def test_obstacles_covering_the_whole_reference_are_accepted_and_reported(cli, tmp_path):
    sets = ["arena.obstacles=[[0,0,1.8]]", "robot.start=[-2.5,-2.5,0]"]
    sc = load_scenario("circle", {"arena.obstacles": [[0, 0, 1.8]],
                                  "robot.start": [-2.5, -2.5, 0.0]})
    (line,) = scenario_warnings(sc)
    assert "the obstacles cover the whole reference" in line
    out = tmp_path / "r.json"
    args = ["run", "--scenario", "circle", "--quiet", "--json", out]
    for item in sets:
        args += ["--set", item]
    code, _, err = cli(*args)
    assert code == 0 and "cover the whole reference" in err
    assert json.loads(out.read_text())["warnings"] == [line]
    # partly covered (the report's own problem) is no warning
    assert scenario_warnings(load_scenario("lissajous")) == []


# --------------------------------------------------------------- bug 7: absurd magnitudes

CIRCLE = ["reference.kind=circle"]


@pytest.mark.parametrize("sets, key, reason", [
    (CIRCLE + ["reference.speed=1e9"], "reference.speed",
     "moves at 1e+09 m/s or more, over 100 × the robot's top speed 1 m/s"),
    (["robot.start=[1.5,0,1e300]"], "robot.start", "heading 1e+300 rad is beyond ±1e+06 rad"),
    (["robot.start=[1.5,0,-1.5e6]"], "robot.start", "beyond ±1e+06 rad"),
    (CIRCLE + ["reference.radius=1e-4", "robot.start=[0.5,0.5,0]"], "reference.radius",
     "turns at 3142 rad/s, over 100 × the robot's top yaw rate 1 rad/s"),
    (CIRCLE + ["reference.phase=1e300"], "reference.phase", "beyond ±1e+06 rad"),
    (["reference.a=1e9"], "reference.a", "moves at 2e+09 m/s or more"),
    (["reference.b=200", "reference.B=0.1"], "reference.b", "turns at 200 rad/s"),
    (["reference.delta=-1e300"], "reference.delta", "beyond ±1e+06 rad"),
    (CIRCLE + ["reference.speed=0.5", "robot.v_range=[0,0.004]"], "reference.speed",
     "over 100 × the robot's top speed 0.004 m/s"),
], ids=["circle-speed", "start-heading", "start-heading-negative", "circle-radius",
        "circle-phase", "lissajous-a", "lissajous-b", "lissajous-delta", "slow-robot"])
def test_a_magnitude_past_its_bound_is_one_line_and_exit_2(cli, sets, key, reason):
    args = ["run", "--quiet"]
    for item in sets:
        args += ["--set", item]
    code, out, err = cli(*args)
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert f"--set: {key}: " in err and reason in err


def test_the_bounds_themselves_load():
    v_top, w_top = 1.0, 1.0  # the default ranges
    circle = load_scenario("circle", {"reference.speed": -MAX_SPEED_RATIO * v_top,
                                      "reference.radius": 1.0})  # turns at 100 rad/s
    assert circle.reference.turn_rate()[0] == MAX_TURN_RATIO * w_top
    load_scenario("lissajous", {"reference.a": 50.0})  # A·a = 100 m/s, a = 50 rad/s
    load_scenario("lissajous", {"robot.start": [1.5, 0.0, MAX_ANGLE],
                                "reference.delta": -MAX_ANGLE})
    reverse = load_scenario("circle", {"robot.v_range": [-2.0, 0.5], "reference.speed": 150.0,
                                       "reference.radius": 2.0})  # top speed |-2| m/s
    assert reverse.reference.speed_floor() == (150.0, "speed")
    with pytest.raises(ScenarioError, match="over 100 × the robot's top yaw rate"):
        load_scenario("circle", {"reference.speed": 100.0, "reference.radius": 0.99})
    with pytest.raises(ScenarioError, match="over 100 × the robot's top speed"):
        load_scenario("circle", {"reference.speed": math.nextafter(100.0, 200.0),
                                 "reference.radius": 2.0})


@pytest.mark.parametrize("csv, reason", [
    ("t,x,y\n0,0,0\n1e-9,1,0\n5,1,1\n", "moves at 1e+09 m/s or more"),
    ("t,x,y,theta\n0,0,0,0\n1,1,0,1e300\n5,1,1,0\n", "ref.csv line 3: theta 1e+300 rad is "
     "beyond ±1e+06 rad"),
], ids=["speed", "theta"])
def test_a_csv_reference_past_the_bounds_is_an_error_naming_the_file(write_scenario, cli, csv,
                                                                      reason):
    path = write_scenario('[reference]\nkind = "csv"\npath = "ref.csv"\n', csv=csv)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert err.value.key == "reference.path" and reason in err.value.reason
    code, out, text = cli("run", "--scenario", path)
    assert code == 2 and out == "" and text.count("\n") == 1
    assert f"{path}: reference.path: " in text


def test_a_fast_csv_segment_is_the_top_speed(write_scenario):
    path = write_scenario('[reference]\nkind = "csv"\npath = "ref.csv"\n',
                          csv="t,x,y\n0,0,0\n1,0.3,0.4\n3,0.3,0.5\n")
    assert load_scenario(path).reference.speed_floor() == pytest.approx((0.5, "path"))
