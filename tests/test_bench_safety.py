"""`tracking bench safety` on a fast subset (a few scenarios of the regression set, few
steps): the figures are the runs' own."""

import json
import shutil

import numpy as np
import pytest

from tracking.controllers import make_controller
from tracking.experiments.bench.safety import (
    REGRESSION_SET,
    SafetyBench,
    per_scenario,
    per_scenario_table,
    summarize,
)
from tracking.experiments.run import run
from tracking.plants import make_simulator
from tracking.problem.generate import HELD_OUT_SET
from tracking.problem.scenario import load_scenario

SUBSET = ["gen-11-000", "gen-11-003", "gen-11-004"]  # Lissajous, CSV curve, circle


@pytest.fixture
def subset(tmp_path):
    d = tmp_path / "set"
    d.mkdir()
    for name in SUBSET:
        for f in REGRESSION_SET.glob(f"{name}.*"):
            shutil.copy(f, d)
    return d


def test_bench_safety_reports_each_controller_plant_and_filter(cli, subset, tmp_path):
    out = tmp_path / "s.json"
    code, stdout, err = cli("bench", "safety", "--scenarios", subset, "--controllers",
                            "baseline,cec", "--sims", "kinematic", "--seeds", "0-1", "--set",
                            "time.duration=8", "--workers", "1", "--json", out)
    assert code == 0, err
    assert "| kinematic | cec | probability |" in stdout  # the default filter
    data = json.loads(out.read_text())
    assert data["scenarios"] == [f"{n}.toml" for n in SUBSET] and data["failed"] == []
    recs = {(r["controller"], r["filter"]): r for r in data["summary"]}
    assert set(recs) == {("baseline", "off"), ("baseline", "probability"), ("cec", "off"),
                         ("cec", "probability")}
    for r in recs.values():
        assert r["runs"] == 6 and r["failed_runs"] == 0
        assert r["runs_with_collision"] <= r["collision_steps"]
    assert recs["baseline", "off"]["ratio_to_baseline"] == pytest.approx(1.0)
    assert recs["baseline", "off"]["interventions"] == 0
    assert "filter_overhead_ms" in recs["cec", "probability"]
    # the filter's own time a step: part of the step, and none without a filter
    for ctrl in ("baseline", "cec"):
        own = recs[ctrl, "probability"]["filter_ms_median"]
        assert 0 < own < recs[ctrl, "probability"]["step_ms_median"]
        assert "filter_ms_median" not in recs[ctrl, "off"]
    # the figures are those of the runs themselves
    te, worst = [], np.inf
    for name in SUBSET:
        sc = load_scenario(subset / f"{name}.toml", {"time.duration": 8})
        for seed in (0, 1):
            r = run(sc, make_simulator("kinematic", sc), make_controller("cec"), seed=seed)
            te.append(r.metrics["tracking_error"])
            worst = min(worst, r.metrics["min_clearance"])
    assert recs["cec", "off"]["mean_tracking_error"] == pytest.approx(np.mean(te))
    assert recs["cec", "off"]["worst_clearance"] == pytest.approx(worst)


def test_bench_safety_generates_its_scenarios_on_request(cli):
    # --filter on: the filter of safety.method (the sampled one here: nothing to compute)
    code, stdout, err = cli("bench", "safety", "--generate", "2", "--controllers", "baseline",
                            "--sims", "kinematic,mujoco", "--seeds", "0", "--filter", "on",
                            "--set", "time.duration=3", "--set", "safety.method=sampled",
                            "--workers", "1")
    assert code == 0, err
    assert "2 generated (seed 0)" in stdout
    assert "| mujoco | baseline | sampled | 2 |" in stdout


@pytest.mark.parametrize("args, words", [
    (["--scenarios", "no-such-dir"], "--scenarios no-such-dir: not a folder"),
    (["--controllers", "pid"], "--controllers pid: unknown controller 'pid'"),
    (["--set", "safety.decay=2"], "safety.decay: must be in (0, 1]"),
    (["--set", "time.duration=-1"], "time.duration: must be > 0"),
    (["--filter", "kernel,magic"], "--filter kernel,magic: want off, on, both or a list"),
])
def test_bench_safety_bad_input_is_one_line(cli, args, words):
    code, _, err = cli("bench", "safety", *args)
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1


def test_bench_safety_puts_every_filter_side_by_side(cli, subset, tmp_path):
    """--filter off,sampled,kernel,probability: one row per filter, each from its runs."""
    out = tmp_path / "f.json"
    code, stdout, err = cli("bench", "safety", "--scenarios", subset, "--controllers",
                            "baseline", "--sims", "kinematic", "--seeds", "0", "--filter",
                            "off,sampled,kernel,probability", "--set", "time.duration=20",
                            "--workers", "1", "--json", out)
    assert code == 0, err
    assert "filter off,sampled,kernel,probability" in stdout
    recs = {r["filter"]: r for r in json.loads(out.read_text())["summary"]}
    assert list(recs) == ["off", "sampled", "kernel", "probability"]
    assert recs["off"]["interventions"] == 0
    assert all(recs[f]["interventions"] > 0 for f in ("sampled", "kernel", "probability"))
    # the baseline alone drives into the obstacles of these scenarios; the filters do not
    # agree to the run: each row is its own filter's
    assert recs["off"]["collision_steps"] > recs["kernel"]["collision_steps"]
    assert recs["off"]["collision_steps"] > recs["probability"]["collision_steps"]
    assert recs["sampled"]["mean_tracking_error"] != recs["kernel"]["mean_tracking_error"]
    assert "filter_overhead_ms" in recs["kernel"]
    from tracking.experiments.bench.safety import parse_filters

    assert parse_filters("both", (("safety.method", "kernel"),)) == ("off", "kernel")
    assert parse_filters("on") == ("probability",)  # the default method


def test_summary_counts_collisions_and_ratios_from_rows():
    rows = [
        {"task_id": str(i), "scenario": f"s{i % 2}.toml", "controller": c, "sim": "kinematic",
         "seed": 0, "status": "ok", "safety.filter": False, "collisions": col,
         "min_clearance": mc, "tracking_error": te, "solver_failures": 0,
         "step_time_ms.median": 0.1, "counters.recoveries": rec}
        for i, (c, col, mc, te, rec) in enumerate([
            ("baseline", 3, -0.2, 100.0, 0), ("baseline", 0, 0.1, 300.0, 0),
            ("gpi", 0, 0.05, 40.0, 2), ("gpi", 1, -0.01, 60.0, 1)])
    ]
    recs = {r["controller"]: r for r in summarize(rows)}
    assert recs["baseline"]["runs_with_collision"] == 1
    assert recs["baseline"]["collision_steps"] == 3
    assert recs["gpi"]["ratio_to_baseline"] == pytest.approx(100.0 / 400.0)
    assert recs["gpi"]["recoveries"] == 3 and recs["gpi"]["worst_clearance"] == -0.01
    assert SafetyBench(scenarios=("a.toml",), controllers=("gpi",), seeds=(0, 1)).tasks()


def test_per_scenario_ratio_of_cec_to_gpi_from_rows():
    rows = [
        {"task_id": f"{sc}{c}{seed}", "scenario": f"dir/{sc}.toml", "controller": c,
         "sim": "kinematic", "seed": seed, "status": "ok", "safety.filter": False,
         "collisions": int(c == "cec" and sc == "b" and seed == 1),
         "tracking_error": te}
        for sc, c, seed, te in [("a", "cec", 0, 30.0), ("a", "cec", 1, 50.0),
                                ("a", "gpi", 0, 20.0), ("a", "gpi", 1, 20.0),
                                ("b", "cec", 0, 10.0), ("b", "cec", 1, 14.0),
                                ("b", "gpi", 0, 24.0), ("b", "gpi", 1, 24.0)]
    ]
    pairs = {p["scenario"]: p for p in per_scenario(rows)}
    assert pairs["a"]["mean_tracking_error"] == {"cec": 40.0, "gpi": 20.0}
    assert pairs["a"]["cec_over_gpi"] == pytest.approx(2.0)
    assert pairs["b"]["cec_over_gpi"] == pytest.approx(0.5)
    assert pairs["b"]["runs_with_collision"] == {"cec": 1, "gpi": 0}
    assert pairs["a"]["seed_spread"] == {"cec": pytest.approx(50.0 / 30.0), "gpi": 1.0}
    assert pairs["b"]["seed_spread"]["cec"] == pytest.approx(1.4)
    table = per_scenario_table(list(pairs.values()))
    assert "| kinematic | off | a | 40.0 | 20.0 | 2.00 |" in table
    assert "| kinematic | off | b | 12.0 (1 hit) | 24.0 | 0.50 |" in table
    assert "CEC / GPI median 1.25, mean 1.25, max 2.00; CEC better on 1 of 2" in table
    assert "seed spread (max/min) CEC worst 1.67 (a), GPI worst 1.00 (b)" in table
    assert per_scenario([r for r in rows if r["controller"] == "gpi"]) == []


def test_bench_safety_runs_a_committed_set_by_name(cli, tmp_path):
    out = tmp_path / "h.json"
    code, stdout, err = cli("bench", "safety", "--set-name", "held-out", "--controllers",
                            "baseline", "--sims", "kinematic", "--seeds", "0", "--filter",
                            "off", "--set", "time.duration=1", "--workers", "2", "--json", out)
    assert code == 0, err
    assert "30 from the held-out set" in stdout
    data = json.loads(out.read_text())
    assert data["scenarios"] == sorted(p.name for p in HELD_OUT_SET.glob("*.toml"))
    assert len(data["scenarios"]) == 30 and data["failed"] == []
