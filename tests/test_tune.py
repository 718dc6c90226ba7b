"""``tracking tune``: real Optuna studies (SQLite storage on disk) whose trials are real
CEC runs through the sweep engine; a real kill of a real subprocess, then a resume."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import signal
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from tracking.experiments.sweep import read_rows
from tracking.experiments.tune import (
    TuneSpec,
    collision_penalty,
    error_bound,
    parse_space,
    run_study,
    score,
)
from tracking.experiments.tune.study import open_study
from tracking.problem.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
SHORT = ["--set", "time.duration=15"]  # 30 steps
TINY = ["--controller", "cec", "--space", "cost.R=0.05:2:log", "--space",
        "cost.heading=report,wrapped", "--trials", "3", "--seeds", "0-1", *SHORT]


def trials_of(out: Path) -> list[optuna.trial.FrozenTrial]:
    return optuna.load_study(study_name="tune", storage=f"sqlite:///{out / 'study.db'}").trials


def rows_by_trial(out: Path) -> dict[int, list[dict]]:
    by: dict[int, list[dict]] = {}
    for r in read_rows(out / "runs.jsonl"):
        by.setdefault(r["trial"], []).append(r)
    return by


def test_tiny_study_runs_end_to_end_and_reports(cli, tmp_path):
    out = tmp_path / "study"
    code, stdout, err = cli("tune", *TINY, "--workers", "2", "--out", out)
    assert code == 0, err
    trials = trials_of(out)
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 3
    rows = rows_by_trial(out)
    for t in trials:
        mine = rows[t.number]
        assert sorted(r["seed"] for r in mine) == [0, 1]
        assert all(r["status"] == "ok" and r["collisions"] == 0 for r in mine)
        assert all(r["cost.R"] == t.params["cost.R"] for r in mine)
        # no collision: the objective is the mean tracking_error of the trial's runs
        assert t.value == pytest.approx(sum(r["tracking_error"] for r in mine) / 2)
    best = min(trials, key=lambda t: t.value)
    assert f"trial {best.number}" in stdout

    code, text, err = cli("tune", "--report", out)
    assert code == 0, err
    table = [ln for ln in text.splitlines() if ln.startswith("| ")]
    assert table[1].startswith(f"| {best.number} |")  # the best trial first
    assert len(table) == 4 and "importance (fANOVA)" in text
    for name in ("history.png", "slice.png", "importances.png"):
        png = out / "report" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, _, err = cli("tune", "--report", out)
    assert code == 2 and "--force" in err and err.count("\n") == 1


def test_killed_study_resumes_without_repeating_finished_trials(tmp_path):
    out = tmp_path / "study"
    args = [sys.executable, "-m", "tracking", "tune", "--controller", "cec", "--space",
            "cost.R=0.05:2:log", "--trials", "3", "--seeds", "0-1", "--set",
            "time.duration=60", "--workers", "1", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(args, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # kill it in the middle of trial 1: trial 0 done, trial 1 with one seed run
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if len(rows_by_trial(out).get(1, [])) == 1:
                break
            time.sleep(0.01)
        assert proc.poll() is None, proc.stderr.read().decode()
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    before = trials_of(out)
    assert before[0].state == TrialState.COMPLETE
    assert before[1].state == TrialState.RUNNING  # what the kill left behind
    assert len(before) == 2

    done = subprocess.run(args + ["--resume"], env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    after = trials_of(out)
    complete = [t for t in after if t.state == TrialState.COMPLETE]
    assert len(complete) == 3
    # the finished trial kept its record and its runs were not repeated
    assert after[0].value == before[0].value
    assert after[0].datetime_complete == before[0].datetime_complete
    rows = rows_by_trial(out)
    assert len(rows[0]) == 2
    # the killed trial is marked failed and its parameters were tried again, once
    assert after[1].state == TrialState.FAIL
    retry = [t for t in after if t.user_attrs.get("retry_of") == 1]
    assert len(retry) == 1 and retry[0].state == TrialState.COMPLETE
    assert retry[0].params == before[1].params
    assert sum(len(rows[t.number]) for t in complete) == 6


COLLIDE = {"cec.slack_penalty": 0.001}  # the obstacle constraints cost next to nothing
SAFE = {"cec.slack_penalty": 1e4}


def collide_spec(seeds=(0,)) -> TuneSpec:
    # 64 steps: the reference passes inside obstacle C1 at steps 55-60; without CEC's veto
    # of a first step into an obstacle, which would stop the cheap-slack setting at C1
    return TuneSpec("cec", parse_space(["cec.slack_penalty=0.001:10000:log"]),
                    seeds=seeds, noise=False,
                    fixed=(("time.duration", 32.0), ("cec.veto", False)))


def enqueued_study(tmp_path, spec, order, prune_p):
    _, study, _ = open_study(tmp_path, None, "tune", spec, resume=False, prune_p=prune_p)
    for params in order:
        study.enqueue_trial(params)
    return run_study(spec, tmp_path, len(order), workers=1, resume=True, prune_p=prune_p,
                     progress=False)


def test_colliding_setting_never_ranks_first_though_it_tracks_closer(tmp_path):
    study = enqueued_study(tmp_path, collide_spec(), [COLLIDE, SAFE], prune_p=0.0)
    colliding, safe = study.trials
    assert colliding.state == safe.state == TrialState.COMPLETE
    assert colliding.user_attrs["collisions"] > 0 and safe.user_attrs["collisions"] == 0
    # the colliding setting tracks the reference (which cuts through C1) more closely...
    assert (colliding.user_attrs["mean_tracking_error"]
            < safe.user_attrs["mean_tracking_error"])
    # ...and still loses
    assert study.best_trial.number == safe.number
    assert colliding.value >= colliding.user_attrs["collision_penalty"]


def test_pruner_stops_a_worse_trial_on_its_first_seeds(tmp_path):
    spec = TuneSpec("cec", parse_space(["cost.R=0.1:100:log"]), seeds=tuple(range(6)),
                    fixed=(("time.duration", 32.0),))
    study = enqueued_study(tmp_path, spec, [{"cost.R": 1.0}, {"cost.R": 100.0}],
                           prune_p=0.1)
    good, sluggish = study.trials
    assert good.state == TrialState.COMPLETE and sluggish.state == TrialState.PRUNED
    rows = rows_by_trial(tmp_path)
    assert len(rows[good.number]) == 6
    assert 2 <= len(rows[sluggish.number]) < 6
    # it was worse on every seed it ran
    by_seed = {r["seed"]: r["tracking_error"] for r in rows[good.number]}
    assert all(r["tracking_error"] > by_seed[r["seed"]] for r in rows[sluggish.number])
    assert sorted(sluggish.intermediate_values) == list(range(len(rows[sluggish.number])))


def test_one_collision_step_outweighs_any_collision_free_error():
    sc = load_scenario("lissajous")
    bound = error_bound(sc)
    penalty = collision_penalty(collide_spec(), {"cec.slack_penalty": 1.0})
    assert penalty == pytest.approx(2 * error_bound(load_scenario("lissajous",
                                                                  {"time.duration": 32.0})))
    penalty = 2 * bound
    worst_free = {"status": "ok", "tracking_error": bound, "collisions": 0}
    grazing = {"status": "ok", "tracking_error": 0.0, "collisions": 1}
    assert score([grazing], penalty)["value"] > score([worst_free], penalty)["value"]
    # one grazing run among many still loses to the worst collision-free trial
    many = [grazing] + [{"status": "ok", "tracking_error": 0.0, "collisions": 0}] * 99
    assert score(many, penalty)["value"] > score([worst_free] * 100, penalty)["value"]
    failed = {"status": "failed", "tracking_error": None, "collisions": None}
    assert score([failed], penalty)["value"] > score([worst_free], penalty)["value"]
    # the bound: every step at the arena corner farthest from the reference, facing away
    assert bound > sc.steps * (3.0 + 3.14)


def test_progress_on_a_terminal_and_quiet_silences_it(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    outputs = []
    for extra in ([], ["--quiet"]):
        leader, follower = pty.openpty()
        fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
        args = [sys.executable, "-m", "tracking", "tune", "--controller", "cec", "--space",
                "cost.R=0.1:1", "--trials", "1", "--seeds", "0", "--set", "time.duration=5",
                "--workers", "1", "--out", str(tmp_path / f"s{len(extra)}"), *extra]
        proc = subprocess.run(args, env=env, stdout=follower, stderr=follower, timeout=120)
        os.close(follower)
        chunks = []
        while True:
            try:
                data = os.read(leader, 4096)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
        os.close(leader)
        assert proc.returncode == 0
        outputs.append(b"".join(chunks).decode(errors="replace"))
    shown, quiet = outputs
    assert "tune: 100%" in shown and "1/1" in shown and "best of 1 trials" in shown
    assert quiet == ""


BAD = [
    (["--space", "cost.R"], "--space cost.R: expected KEY=LOW:HIGH"),
    (["--space", "cost.R=1:x"], "'x' is not a number"),
    (["--space", "cost.R=2:1"], "need LOW < HIGH"),
    (["--space", "cost.R=1:1"], "need LOW < HIGH"),
    (["--space", "cost.R=0:1:log"], "a log range needs LOW > 0"),
    (["--space", "cost.R=-1:1:log"], "a log range needs LOW > 0"),
    (["--space", "cost.R=1:2:lin"], "LOW:HIGH or LOW:HIGH:log"),
    (["--space", "cec.horizon=5.5:9"], "whole number"),
    (["--space", "cec.horizn=5:9"], "unknown option cec.horizn"),
    (["--space", "cost.foo=1:2"], "cost.foo: unknown key"),
    (["--space", "colour.R=1:2"], "unknown key"),
    (["--space", "cost.R=1:2", "--space", "cost.R=3:4"], "given twice"),
    (["--space", "cost.heading=report"], "two or more"),
    (["--space", "cost.heading=report,cosine"], "cost.heading: must be one of"),
    (["--space", "cost.gamma=0.5:1.5"], "cost.gamma: must be in (0, 1]"),
    (["--space", "cec.horizon=0:5"], "horizon: must be >= 1"),
    (["--space", "cost.R=1:2", "--set", "cost.R=3"], "also given with --set"),
    (["--space", "cost.R=1:2", "--scenarios", "nowhere.toml"], "no such scenario"),
    (["--space", "cost.R=1:2", "--seeds", "3-1"], "reversed"),
    ([], "--space: give at least one"),
]


@pytest.mark.parametrize("extra, words", BAD, ids=[w for _, w in BAD])
def test_bad_input_is_one_line_and_exit_2(cli, tmp_path, extra, words):
    out = tmp_path / "study"
    code, stdout, err = cli("tune", "--controller", "cec", "--trials", "2", "--out", out,
                            *extra)
    assert code == 2
    assert err.count("\n") == 1 and words in err, err
    assert "Traceback" not in err and stdout == ""
    assert not out.exists()  # nothing made before the input is known good


@pytest.mark.parametrize("args, words", [
    (["--controller", "cec", "--space", "cost.R=1:2", "--out", "x"], "--trials"),
    (["--report", "nowhere"], "holds no study"),
    (["--report", "x", "--space", "cost.R=1:2"], "--space would run one"),
    (["--controller", "cec", "--space", "cost.R=1:2", "--trials", "0", "--out", "x"],
     "--trials 0: must be >= 1"),
])
def test_bad_command_lines_are_one_line_and_exit_2(cli, tmp_path, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    code, _, err = cli("tune", *args)
    assert code == 2 and err.count("\n") == 1 and words in err, err


def test_a_second_run_needs_resume_and_a_resume_the_same_study(cli, tmp_path):
    out = tmp_path / "study"
    base = ["--controller", "cec", "--space", "cost.R=0.1:1", "--trials", "1", "--seeds",
            "0", "--set", "time.duration=5", "--workers", "1", "--out", out, "--quiet"]
    assert cli("tune", *base)[0] == 0
    code, _, err = cli("tune", *base)
    assert code == 2 and "pass --resume" in err
    code, _, err = cli("tune", *base[:3], "cost.R=0.1:2", *base[4:], "--resume")
    assert code == 2 and "differs in: space" in err
    code, _, err = cli("tune", *base, "--resume")  # already at 1 trial: nothing to do
    assert code == 0 and len(trials_of(out)) == 1
    code, _, err = cli("tune", "--controller", "cec", "--space", "cost.R=0.1:1", "--trials",
                       "1", "--out", tmp_path / "fresh", "--resume")
    assert code == 2 and "holds no study" in err


def test_one_study_at_a_time_per_directory(cli, tmp_path):
    out = tmp_path / "study"
    out.mkdir()
    with open(out / "tune.lock", "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)  # another tune holds it
        code, _, err = cli("tune", "--controller", "cec", "--space", "cost.R=0.1:1",
                           "--trials", "1", "--set", "time.duration=5", "--out", out)
    assert code == 2 and "another tracking tune is running" in err
    assert json.dumps(sorted(p.name for p in out.iterdir())) == '["tune.lock"]'


def test_processes_with_their_own_out_share_one_storage_url(cli, tmp_path):
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    base = ["--controller", "cec", "--space", "cost.R=0.1:1", "--seeds", "0", "--set",
            "time.duration=5", "--workers", "1", "--storage", url, "--quiet"]
    assert cli("tune", *base, "--trials", "1", "--out", tmp_path / "a")[0] == 0
    code, _, err = cli("tune", *base, "--trials", "2", "--out", tmp_path / "b", "--resume")
    assert code == 0, err
    trials = optuna.load_study(study_name="tune", storage=url).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 2
    assert list(rows_by_trial(tmp_path / "a")) == [0]
    assert list(rows_by_trial(tmp_path / "b")) == [1]
    assert not (tmp_path / "a" / "study.db").exists()
    code, text, err = cli("tune", "--report", tmp_path / "a", "--storage", url)
    assert code == 0 and "trials: 2 complete" in text, err


def test_ray_backend_gives_the_local_backends_trials(tmp_path):
    spec = TuneSpec("cec", parse_space(["cost.R=0.1:2:log"]), seeds=(0, 1),
                    fixed=(("time.duration", 10.0),))
    values = {}
    for backend in ("local", "ray"):
        study = run_study(spec, tmp_path / backend, 2, backend=backend, workers=2,
                          progress=False)
        values[backend] = [(t.params, t.value) for t in study.trials]
    assert values["ray"] == values["local"]
    assert len(values["local"]) == 2
