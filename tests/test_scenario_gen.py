"""`tracking scenarios generate`: valid, solvable, varied scenarios as ordinary files."""

from pathlib import Path

import numpy as np

from tracking.problem.generate import PASSAGE, generate, solvability_problems
from tracking.problem.scenario import load_scenario

REGRESSION = Path(__file__).resolve().parents[1] / "tracking" / "scenarios" / "generated"


def test_generated_files_load_and_keep_the_rule(cli, tmp_path):
    code, out, err = cli("scenarios", "generate", "--count", "15", "--seed", "3",
                         "--out", tmp_path / "g")
    assert code == 0, err
    tomls = sorted((tmp_path / "g").glob("*.toml"))
    assert len(tomls) == 15
    kinds, n_obstacles, turn_rates = set(), set(), []
    for path in tomls:
        sc = load_scenario(path)
        assert solvability_problems(sc) == [], path.name
        kinds.add(sc.reference.kind)
        n_obstacles.add(len(sc.arena.obstacles))
        refs = sc.reference.sample(np.arange(sc.steps + 1))
        turn_rates.append(np.abs(np.diff(np.unwrap(refs[:, 2]))).max() / sc.dt)
        assert np.hypot(*(np.array(sc.robot.start[:2]) - refs[0, :2])) >= 0.3 - 1e-9
    assert kinds == {"lissajous", "circle", "csv"}
    assert n_obstacles <= {1, 2, 3, 4, 5} and len(n_obstacles) >= 3
    assert min(turn_rates) < 0.5 and max(turn_rates) > 1.0  # slow to beyond the ω limit
    assert len(list((tmp_path / "g").glob("*.csv"))) == sum(
        load_scenario(p).reference.kind == "csv" for p in tomls)


def test_some_references_pass_through_obstacles():
    through = 0
    for g in generate(15, 3):
        sc = g.scenario
        refs = sc.reference.sample(np.arange(sc.steps + 1))
        through += bool(sc.arena.clearance(refs[:, :2]).min() < 0)
    assert through >= 3


def test_generate_refuses_to_overwrite_without_force(cli, tmp_path):
    out = tmp_path / "g"
    assert cli("scenarios", "generate", "--count", "2", "--out", out)[0] == 0
    first = (out / "gen-0-000.toml").read_text()
    (out / "gen-0-000.toml").write_text("# mine\n")
    code, _, err = cli("scenarios", "generate", "--count", "2", "--out", out)
    assert code == 2 and "pass --force" in err and len(err.strip().splitlines()) == 1
    assert (out / "gen-0-000.toml").read_text() == "# mine\n"
    assert cli("scenarios", "generate", "--count", "2", "--out", out, "--force")[0] == 0
    assert (out / "gen-0-000.toml").read_text() == first


def test_the_draw_depends_on_seed_and_index_only():
    a, b = generate(4, 7), generate(6, 7)
    assert [g.toml for g in a] == [g.toml for g in b[:4]]
    assert generate(1, 8)[0].toml != a[0].toml


def test_the_rule_names_what_is_broken():
    sc = load_scenario("lissajous", {"arena.obstacles": [[0.0, 0.0, 0.5], [1.2, 0.0, 0.5]],
                                     "robot.start": [0.0, -2.0, 0.0]})
    problems = solvability_problems(sc)
    assert any("obstacles 1 and 2 leave 0.200 m" in p for p in problems)
    wall = load_scenario("lissajous", {"arena.obstacles": [[2.7, 0.0, 0.2]]})
    assert any("obstacle 1 leaves 0.100 m to a wall" in p for p in solvability_problems(wall))
    # the report's problem: its start is fine, its reference comes 0.3 m inside C1
    assert solvability_problems(load_scenario("lissajous")) == []
    assert PASSAGE >= 4 * 0.098  # MuJoCo's chassis fits through twice over


def test_the_committed_regression_set_is_the_generators_seed_11():
    tomls = sorted(REGRESSION.glob("*.toml"))
    assert len(tomls) == 30
    for g, path in zip(generate(30, 11), tomls, strict=True):
        assert path.name == f"{g.name}.toml" and path.read_text() == g.toml
        if g.csv is not None:
            assert (REGRESSION / f"{g.name}.csv").read_text() == g.csv
        assert solvability_problems(load_scenario(path)) == []
