"""Scenario files: defaults are the report's problem; every bad input is one clear error."""

import math

import numpy as np
import pytest

from tracking.core.errors import ScenarioError
from tracking.problem.scenario import load_scenario, parse_value


def test_builtin_report_scenario_is_the_reports_problem():
    sc = load_scenario("report")
    assert (sc.dt, sc.steps) == (0.5, 240)
    assert sc.robot.start == (1.5, 0.0, math.pi / 2)
    assert sc.robot.v_range == (0.0, 1.0) and sc.robot.w_range == (-1.0, 1.0)
    assert sc.noise.sigma == (0.04, 0.04, 0.004)
    assert sc.arena.bounds == (-3.0, 3.0, -3.0, 3.0)
    assert sc.arena.obstacles == ((-2.0, -2.0, 0.5), (1.0, 2.0, 0.5))
    np.testing.assert_array_equal(sc.cost.Q_matrix, 10 * np.eye(2))
    assert (sc.cost.q, sc.cost.gamma, sc.cost.heading) == (10.0, 0.9, "report")
    np.testing.assert_array_equal(sc.cost.R_matrix, np.eye(2))
    ref = sc.reference
    assert (ref.kind, ref.A, ref.B, ref.delta) == ("lissajous", 2.0, 2.0, math.pi / 2)
    assert ref.a == pytest.approx(2 * math.pi / 50) and ref.b == pytest.approx(3 * ref.a)


def test_an_empty_file_takes_every_default(write_scenario):
    sc = load_scenario(write_scenario(""))
    assert sc.fingerprint() == load_scenario("lissajous").fingerprint()
    assert sc.name == "scen"  # the file's stem when no name is given


def test_file_values_and_overrides_apply_with_overrides_last(write_scenario):
    path = write_scenario('name = "mine"\n[cost]\nQ = [[2.0, 0.5], [0.5, 3.0]]\nq = 4\n'
                          '[time]\nduration = 10.0\n')
    sc = load_scenario(path, {"cost.q": 7.5, "reference.A": 1.0})
    assert sc.name == "mine" and sc.steps == 20
    assert sc.cost.Q == ((2.0, 0.5), (0.5, 3.0))
    assert sc.cost.q == 7.5 and sc.reference.A == 1.0


def test_set_values_are_parsed_as_toml_or_bare_strings():
    assert parse_value("5") == 5 and parse_value("0.5") == 0.5
    assert parse_value("[[1, 0], [0, 2]]") == [[1, 0], [0, 2]]
    assert parse_value("true") is True and parse_value("circle") == "circle"


def test_switching_the_reference_kind_by_override():
    sc = load_scenario("lissajous", {"reference.kind": "circle", "reference.radius": 1.0})
    assert sc.reference.kind == "circle" and sc.reference.radius == 1.0


def test_fingerprint_changes_with_the_problem_but_not_the_name(write_scenario):
    base = load_scenario("lissajous")
    assert load_scenario(write_scenario('name = "other"')).fingerprint() == base.fingerprint()
    assert load_scenario("lissajous", {"cost.q": 11}).fingerprint() != base.fingerprint()


def test_builtin_lissajous_is_the_reports_problem_with_the_tuned_cost():
    """The default scenario: the report's problem (the `report` scenario's every table
    but the cost) with the tuned cost, R = 0.1I and the wrapped heading term."""
    sc, report = load_scenario("lissajous"), load_scenario("report")
    np.testing.assert_array_equal(sc.cost.Q_matrix, 10 * np.eye(2))
    np.testing.assert_array_equal(sc.cost.R_matrix, 0.1 * np.eye(2))
    assert (sc.cost.q, sc.cost.gamma, sc.cost.heading) == (10.0, 0.9, "wrapped")
    assert load_scenario("lissajous", {"cost.R": 1.0, "cost.heading": "report"}
                         ).to_dict()["cost"] == report.to_dict()["cost"]


def test_heading_form_is_part_of_the_fingerprint():
    base = load_scenario("lissajous")
    assert base.cost.heading == "wrapped"
    other = load_scenario("lissajous", {"cost.heading": "report"})
    assert other.cost.heading == "report"
    assert other.fingerprint() != base.fingerprint()
    assert load_scenario("lissajous", {"cost.heading": "wrapped"}).fingerprint() == \
        base.fingerprint()


def test_builtin_report_scenario_holds_the_reports_cost_on_the_default_problem():
    sc, default = load_scenario("report"), load_scenario("lissajous")
    np.testing.assert_array_equal(sc.cost.Q_matrix, 10 * np.eye(2))
    np.testing.assert_array_equal(sc.cost.R_matrix, np.eye(2))
    assert (sc.cost.q, sc.cost.gamma, sc.cost.heading) == (10.0, 0.9, "report")
    mine, theirs = sc.to_dict(), default.to_dict()
    for table in ("time", "robot", "noise", "reference", "arena"):
        assert mine[table] == theirs[table], table


def test_csv_fingerprint_follows_the_data_not_the_path(write_scenario, tmp_path):
    a = write_scenario('[reference]\nkind = "csv"\npath = "a.csv"\n', csv="t,x,y\n0,0,0\n1,1,0\n",
                       csv_name="a.csv")
    fa = load_scenario(a).fingerprint()
    (tmp_path / "a.csv").write_text("t,x,y\n0,0,0\n1,1,0.5\n")
    assert load_scenario(a).fingerprint() != fa


BAD = [
    # (file text, csv text or None, key named, words in the reason)
    ("[time\ndt = 1", None, None, "invalid TOML"),
    ("[time]\nstep = 1", None, "time.step", "unknown key"),
    ("colour = 1", None, "colour", "unknown key"),
    ("[reference]\nradius = 1.0", None, "reference.radius", "unknown key for kind 'lissajous'"),
    ('[time]\ndt = "fast"', None, "time.dt", "finite number"),
    ("[robot]\nstart = [1.0, 2.0]", None, "robot.start", "list of 3"),
    ("[noise]\nsigma = [0.1, 0.1, 0.1, 0.1]", None, "noise.sigma", "list of 3"),
    ("[time]\ndt = 0", None, "time.dt", "> 0"),
    ("[time]\ndt = -0.5", None, "time.dt", "> 0"),
    ("[time]\nduration = 10.3", None, "time.duration", "whole number"),
    ("[arena]\nbounds = [3.0, -3.0, -3.0, 3.0]", None, "arena.bounds", "xmin < xmax"),
    ("[robot]\nv_range = [1.0, 0.0]", None, "robot.v_range", "low < high"),
    ("[robot]\nw_range = [1.0, -1.0]", None, "robot.w_range", "low < high"),
    ("[cost]\nQ = [[1.0, 2.0], [0.0, 1.0]]", None, "cost.Q", "symmetric"),
    ("[cost]\nQ = [[1.0, 2.0], [2.0, 1.0]]", None, "cost.Q", "positive definite"),
    ("[cost]\nR = -1.0", None, "cost.R", "> 0"),
    ("[cost]\nR = [[1.0, 0.0]]", None, "cost.R", "2x2"),
    ("[cost]\nq = 0", None, "cost.q", "> 0"),
    ("[cost]\ngamma = 1.5", None, "cost.gamma", "(0, 1]"),
    ("[cost]\ngamma = 0.0", None, "cost.gamma", "(0, 1]"),
    ('[cost]\nheading = "quartic"', None, "cost.heading", "must be one of report, wrapped"),
    ("[cost]\nheading = 2", None, "cost.heading", "must be a str"),
    ("[robot]\nstart = [4.0, 0.0, 0.0]", None, "robot.start", "outside the arena"),
    ("[robot]\nstart = [-2.1, -2.0, 0.0]", None, "robot.start", "inside obstacle 1"),
    ("[robot]\nstart = [1.0, 1.3, 0.0]\nradius = 0.25", None, "robot.start",
     "footprint radius 0.25"),
    ('[reference]\nkind = "spiral"', None, "reference.kind", "must be one of"),
    ('[reference]\nkind = "csv"\npath = "missing.csv"', None, "reference.path", "not found"),
    ('[reference]\nkind = "csv"\npath = "ref.csv"', "\xff\xfe\x00binary", "reference.path",
     "cannot read"),
    ('[reference]\nkind = "csv"\npath = "ref.csv"', "t,x,y\n0,0,zero\n1,0,0\n",
     "reference.path", "not a number"),
    ('[reference]\nkind = "csv"\npath = "ref.csv"', "t,x,y\n0,0,0\n2,1,0\n1,2,0\n",
     "reference.path", "not increasing"),
    ('[reference]\nkind = "csv"\npath = "ref.csv"', "t,x,y\n0,0,0\n", "reference.path",
     "at least 2 rows"),
    ("[arena]\nobstacles = [[0.0, 0.0]]", None, "arena.obstacles", "[cx, cy, radius]"),
    ("time = 5", None, "time", "must be a table"),
]


@pytest.mark.parametrize("text, csv, key, reason", BAD, ids=[b[3] + "-" + str(b[2]) for b in BAD])
def test_bad_scenario_is_one_clear_error(write_scenario, tmp_path, cli, text, csv, key, reason):
    if csv is not None and csv.startswith("\xff"):
        (tmp_path / "ref.csv").write_bytes(b"\xff\xfe\x00\x81binary")
        path = write_scenario(text)
    else:
        path = write_scenario(text, csv=csv)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert err.value.key == key
    assert reason in err.value.reason
    code, out, errtext = cli("run", "--scenario", path)
    assert code == 2
    lines = errtext.strip().splitlines()
    assert len(lines) == 1, errtext
    assert str(path) in lines[0] and reason in lines[0] and (key is None or key in lines[0])
    assert "Traceback" not in errtext and out == ""


@pytest.mark.parametrize("setting, key, reason", [
    ("cost.q=-1", "cost.q", "> 0"),
    ("cost.gamma=2", "cost.gamma", "(0, 1]"),
    ("cost.heading=cosine", "cost.heading", "must be one of"),
    ("time.dtt=1", "time.dtt", "unknown key"),
    ("robot.start=[9,9,0]", "robot.start", "outside the arena"),
])
def test_bad_set_override_names_set_and_the_key(cli, setting, key, reason):
    code, _, err = cli("run", "--set", setting)
    assert code == 2
    assert err.count("\n") == 1 and "--set" in err and key in err and reason in err


def test_unknown_builtin_or_missing_file_is_a_clear_error(cli):
    code, _, err = cli("run", "--scenario", "no_such_scenario")
    assert code == 2 and "no such scenario file or built-in" in err and "lissajous" in err


@pytest.mark.parametrize("setting, key, reason", [
    ("noise.sigma=[1e300, 0.04, 0.004]", "noise.sigma", "at most the arena's size 6 m"),
    ("noise.sigma=[0.04, 0.04, 7.0]", "noise.sigma", "2π rad in θ"),
    ("cost.Q=1e300", "cost.Q", "weights must be <= 1e+06"),
    ("cost.R=[[1e7, 0], [0, 1]]", "cost.R", "weights must be <= 1e+06"),
    ("cost.q=1e9", "cost.q", "must be <= 1e+06"),
])
def test_magnitudes_without_meaning_are_refused(cli, setting, key, reason):
    code, out, err = cli("run", "--set", setting)
    assert code == 2 and out == "" and err.count("\n") == 1
    assert f"--set: {key}" in err and reason in err


def test_the_largest_allowed_magnitudes_load():
    sc = load_scenario("lissajous", {"noise.sigma": [6.0, 6.0, 2 * math.pi], "cost.Q": 1e6,
                                     "cost.q": 1e6, "cost.R": 1e6})
    assert sc.noise.sigma == (6.0, 6.0, 2 * math.pi) and sc.cost.Q_matrix[0, 0] == 1e6
