"""The executor: dead workers cost no row, and GPI policies are solved once.

A worker is killed with the executor's test hook (``TRACKING_TEST_KILL*``, see
:mod:`tracking.experiments.executor`): the worker of a chosen run sends itself SIGKILL,
as the OOM killer or a preempted node would."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tracking.core.errors import UserError
from tracking.experiments import registry
from tracking.experiments.executor import Executor
from tracking.experiments.sweep import SweepSpec, read_rows

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ["--seeds", "0-5", "--set", "time.duration=10", "--workers", "2", "--no-progress"]
TINY_GPI = ["gpi.n_xy=5", "gpi.xy_half_width=1.0", "gpi.xy_center_spacing=0.3",
            "gpi.n_theta=6", "gpi.theta_center_spacing=0.8", "gpi.n_v=2", "gpi.n_w=3"]
# A grid whose solve (about 3 s here) outlasts a short run, so two workers that both
# need its policy would solve it side by side.
SMALL_GPI = ["gpi.n_xy=11", "gpi.xy_half_width=1.0", "gpi.xy_center_spacing=0.15",
             "gpi.n_theta=10", "gpi.theta_center_spacing=0.5", "gpi.n_v=3", "gpi.n_w=5"]


def _ids():
    """The task ids of the sweep SWEEP describes, in task order."""
    spec = SweepSpec(seeds=tuple(range(6)), fixed=(("time.duration", 10),))
    return [t.task_id for t in spec.tasks()]


def _sweep(tmp_path, *extra, env=None):
    cmd = [sys.executable, "-m", "tracking", "sweep", *SWEEP, "--out", str(tmp_path / "s"),
           *extra]
    full = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    return subprocess.run(cmd, env=full, cwd=tmp_path, capture_output=True, text=True,
                          timeout=600)


@pytest.mark.parametrize("backend", ["local", "ray"])
def test_a_killed_worker_costs_no_row_and_a_run_that_always_dies_is_a_failed_row(
        tmp_path, backend):
    ids = _ids()
    once, always = ids[2], ids[4]
    marks = tmp_path / "marks"
    marks.mkdir()
    res = _sweep(tmp_path, "--backend", backend, "--max-retries", "1",
                 env={"TRACKING_TEST_KILL_ONCE": once, "TRACKING_TEST_KILL_MARKER": str(marks),
                      "TRACKING_TEST_KILL": always})
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    assert (marks / once).exists(), "the worker of the chosen run was never killed"
    rows = read_rows(tmp_path / "s" / "runs.jsonl")
    assert sorted(r["task_id"] for r in rows) == sorted(ids)  # every row, once each
    by_id = {r["task_id"]: r for r in rows}
    assert all(by_id[i]["status"] == "ok" for i in ids if i != always)
    lost = by_id[always]
    assert lost["status"] == "failed" and lost["tracking_error"] is None
    cause = "signal 9" if backend == "local" else "WorkerCrashedError"
    assert lost["error"] == f"worker died ({cause}) 2 times", lost["error"]
    assert len((tmp_path / "s" / "runs.csv").read_text().strip().splitlines()) == 7
    agg = json.loads((tmp_path / "s" / "aggregate.json").read_text())
    assert (agg[0]["n"], agg[0]["failed"]) == (5, 1)
    if backend == "local":
        assert f"during run {once}; running it again (retry 1 of 1)" in res.stderr


def test_max_retries_zero_loses_the_run_at_its_first_death(tmp_path):
    ids = _ids()
    marks = tmp_path / "marks"
    marks.mkdir()
    res = _sweep(tmp_path, "--max-retries", "0", "--quiet",
                 env={"TRACKING_TEST_KILL_ONCE": ids[0], "TRACKING_TEST_KILL_MARKER": str(marks)})
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    rows = {r["task_id"]: r for r in read_rows(tmp_path / "s" / "runs.jsonl")}
    assert len(rows) == 6 and rows[ids[0]]["error"] == "worker died (signal 9) once"


def test_bench_safety_goes_on_past_a_dead_worker(cli, tmp_path, monkeypatch):
    from tracking.experiments.bench.safety import REGRESSION_SET, SafetyBench

    folder = tmp_path / "set"
    folder.mkdir()
    scenario = folder / "gen-11-000.toml"
    scenario.write_text((REGRESSION_SET / "gen-11-000.toml").read_text())
    bench = SafetyBench(scenarios=(str(scenario),), controllers=("baseline",), seeds=(0, 1, 2),
                        filters=("off",), fixed=(("time.duration", 3),))
    victim = bench.tasks()[1]
    monkeypatch.setenv("TRACKING_TEST_KILL_ONCE", victim.task_id)
    monkeypatch.setenv("TRACKING_TEST_KILL_MARKER", str(tmp_path))
    code, out, err = cli("bench", "safety", "--scenarios", folder, "--controllers", "baseline",
                         "--sims", "kinematic", "--seeds", "0-2", "--filter", "off", "--set",
                         "time.duration=3", "--workers", "2", "--json", tmp_path / "b.json")
    assert code == 0, err
    assert (tmp_path / victim.task_id).exists(), "the worker was never killed"
    data = json.loads((tmp_path / "b.json").read_text())
    assert data["failed"] == [] and data["summary"][0]["runs"] == 3


def test_a_study_whose_every_run_loses_its_worker_once_scores_as_without(tmp_path,
                                                                          monkeypatch):
    from optuna.trial import TrialState

    from tracking.experiments.tune import TuneSpec, parse_space, run_study

    spec = TuneSpec("baseline", parse_space(["baseline.k_v=0.3:0.6"]), seeds=(0, 1),
                    fixed=(("time.duration", 5.0),))
    calm = run_study(spec, tmp_path / "calm", 1, workers=1, progress=False)
    marks = tmp_path / "marks"
    marks.mkdir()
    monkeypatch.setenv("TRACKING_TEST_KILL_ONCE", "*")
    monkeypatch.setenv("TRACKING_TEST_KILL_MARKER", str(marks))
    hit = run_study(spec, tmp_path / "hit", 1, workers=2, progress=False)
    assert len(list(marks.iterdir())) == 2  # both runs' workers died once
    assert [t.state for t in hit.trials] == [TrialState.COMPLETE]
    assert hit.trials[0].value == calm.trials[0].value
    rows = read_rows(tmp_path / "hit" / "runs.jsonl")
    assert sorted(r["seed"] for r in rows) == [0, 1] and all(r["status"] == "ok" for r in rows)


def _solves(text: str) -> list[str]:
    return [line for line in text.splitlines() if "gpi: solving the policy" in line]


def test_a_sweep_solves_a_policy_its_workers_share_once(tmp_path):
    # Two workers run the two seeds of one GPI configuration: one solve, then the cache.
    sets = [x for kv in TINY_GPI for x in ("--set", kv)]
    cmd = [sys.executable, "-m", "tracking", "sweep", "--controllers", "gpi", "--seeds", "0-1",
           "--set", "time.duration=5", *sets, "--workers", "2", "--no-progress",
           "--out", str(tmp_path / "s")]
    env = dict(os.environ, PYTHONPATH=str(ROOT), XDG_CACHE_HOME=str(tmp_path / "cache"))
    res = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    assert len(_solves(res.stderr)) == 1, res.stderr
    assert len(list((tmp_path / "cache" / "tracking" / "gpi").glob("*.npz"))) == 1
    assert [r["status"] for r in read_rows(tmp_path / "s" / "runs.jsonl")] == ["ok", "ok"]


def test_bench_safety_solves_each_plants_policy_once(cli, tmp_path, monkeypatch):
    # Bug 4: MuJoCo's plant raises robot.radius, so its policy has its own fingerprint; it
    # must be solved once too, not by each worker that runs a MuJoCo seed.
    from tracking.experiments.bench.safety import REGRESSION_SET

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    folder = tmp_path / "set"
    folder.mkdir()
    (folder / "gen-11-000.toml").write_text((REGRESSION_SET / "gen-11-000.toml").read_text())
    sets = [x for kv in SMALL_GPI for x in ("--set", kv)]
    code, _, err = cli("bench", "safety", "--scenarios", folder, "--controllers", "gpi",
                       "--sims", "kinematic,mujoco", "--seeds", "0-2", "--filter", "off",
                       "--set", "time.duration=3", *sets, "--workers", "2")
    assert code == 0, err
    solves = _solves(err)
    assert len(solves) == 2, err  # one per plant
    assert len(set(solves)) == 2  # two different policies (cache files)
    assert len(list((tmp_path / "cache" / "tracking" / "gpi").glob("*.npz"))) == 2


def test_the_registry_maps_every_namespace_and_follows_the_controller_registry(monkeypatch):
    from tracking.controllers import CONTROLLERS
    from tracking.controllers.safety import SafetyOptions
    from tracking.output.render import VideoOptions
    from tracking.plants.kinematic import KinematicSimulator

    assert registry.options_class("safety") is SafetyOptions
    assert registry.options_class("video") is VideoOptions
    assert registry.options_class("kinematic") is KinematicSimulator.Options
    assert {"baseline", "gpi", "kinematic", "mujoco", "video", "safety"} <= registry.namespaces()
    with pytest.raises(UserError, match="unknown option namespace"):
        registry.options_class("colour")
    # a controller registered at run time (a plugin) has its namespace at once
    monkeypatch.setitem(CONTROLLERS, "flaky", "tests.sweep_helpers:FlakyController")
    from tests.sweep_helpers import FlakyOptions

    assert registry.options_class("flaky") is FlakyOptions
    assert registry.build("flaky", {"fail_at_step": 3}).fail_at_step == 3
    with pytest.raises(UserError, match="flaky.fail_at_stp"):
        registry.build("flaky", {"fail_at_stp": 3})


def test_bad_executor_arguments_are_one_clear_error():
    with pytest.raises(UserError, match="--max-retries -1: must be >= 0"):
        Executor(max_retries=-1)
    with pytest.raises(UserError, match="unknown backend 'dask'"):
        Executor(backend="dask")


def _pid(job):
    return os.getpid()


def test_local_workers_keep_to_a_group_of_jobs():
    """With ``group``, a free local worker takes its group's next job first, then a group
    no other worker is on: every group runs in one worker but the last (the worker done
    first joins it), and every job runs once."""
    jobs = [f"{g}{i}" for g in "abcdef" for i in range(4)]
    done = {}
    with Executor(workers=2) as ex:
        ex.map(_pid, jobs, key=str, on_done=done.__setitem__,
               on_lost=lambda job, cause: pytest.fail(cause), group=lambda job: job[0])
    assert sorted(done) == sorted(jobs) and len(set(done.values())) == 2
    workers = {g: {done[j] for j in jobs if j[0] == g} for g in "abcdef"}
    assert sum(len(pids) > 1 for pids in workers.values()) <= 1
