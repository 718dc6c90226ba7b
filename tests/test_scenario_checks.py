"""Input checks users need (issue 11, item 6): a reference that leaves the arena is an
error; a start inside the walls' margin and obstacles covering the whole reference are
accepted with a one-line warning, printed and written to the result file."""

import json

import pytest

from tracking.core.errors import ScenarioError
from tracking.problem.scenario import WALL_MARGIN, load_scenario, scenario_warnings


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
