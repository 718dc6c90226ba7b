"""Sweeps: tidy rows, aggregates, resume after a kill, failures recorded, Ray = local."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tracking.controllers import CONTROLLERS
from tracking.core.errors import UserError
from tracking.experiments.sweep import (
    SweepSpec,
    aggregate,
    parse_grid,
    parse_seeds,
    read_rows,
    run_sweep,
)

ROOT = Path(__file__).resolve().parents[1]
TIMING = {"run_wall_s", "step_time_ms.mean", "step_time_ms.median", "step_time_ms.p99",
          "step_time_ms.max"}


def _spec(**kw):
    base = dict(grid=(("baseline.k_v", (0.4, 0.55)),), seeds=(0, 1, 2), noise=True,
                fixed=(("time.duration", 30.0),))
    base.update(kw)
    return SweepSpec(**base)


def _strip(rows):
    return sorted(({k: v for k, v in r.items() if k not in TIMING} for r in rows),
                  key=lambda r: r["task_id"])


def test_grid_and_seed_syntax():
    assert parse_grid(["cost.gamma=1,0.9", "cost.Q=[[1,0],[0,2]],5"]) == (
        ("cost.gamma", (1, 0.9)), ("cost.Q", ([[1, 0], [0, 2]], 5)))
    assert parse_seeds("0-3,7") == (0, 1, 2, 3, 7)
    with pytest.raises(UserError, match="reversed"):
        parse_seeds("5-1")
    with pytest.raises(UserError, match="expected KEY=V1,V2"):
        parse_grid(["cost.gamma"])


def test_tasks_are_the_product_and_ids_are_stable():
    spec = _spec(controllers=("baseline",), sims=("kinematic",))
    tasks = spec.tasks()
    assert len(tasks) == 2 * 3
    assert len({t.task_id for t in tasks}) == 6
    assert [t.task_id for t in _spec().tasks()] == [t.task_id for t in tasks]


def test_rows_hold_swept_keys_and_every_metric(tmp_path):
    store = run_sweep(_spec(), tmp_path / "s", workers=1, progress=False)
    rows = store.ordered_rows()
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)
    header = (tmp_path / "s" / "runs.csv").read_text().splitlines()[0].split(",")
    for col in ("baseline.k_v", "controller", "sim", "seed", "tracking_error", "seed_error",
                "position_rmse", "max_position_error", "heading_rmse", "min_clearance",
                "collisions", "cost", "step_time_ms.median", "solver_failures"):
        assert col in header
    assert len(read_rows(tmp_path / "s" / "runs.jsonl")) == 6
    agg = json.loads((tmp_path / "s" / "aggregate.json").read_text())
    assert [a["baseline.k_v"] for a in agg] == [0.4, 0.55] and all(a["n"] == 3 for a in agg)


def test_aggregate_gives_mean_std_and_student_t_interval():
    rows = [{"task_id": str(i), "controller": "c", "sim": "s", "noise": True, "seed": i,
             "status": "ok", "tracking_error": v} for i, v in enumerate([1.0, 2.0, 6.0])]
    m = aggregate(rows, [])[0]["metrics"]["tracking_error"]
    assert m["mean"] == pytest.approx(3.0)
    assert m["std"] == pytest.approx(math.sqrt(7.0))
    assert m["ci95"] == pytest.approx(4.302652729911275 * math.sqrt(7.0) / math.sqrt(3))


def test_an_existing_sweep_is_never_overwritten_and_resume_must_match(tmp_path):
    run_sweep(_spec(seeds=(0,)), tmp_path / "s", workers=1, progress=False)
    with pytest.raises(UserError, match="holds a sweep already"):
        run_sweep(_spec(seeds=(0,)), tmp_path / "s", workers=1, progress=False)
    with pytest.raises(UserError, match="differs in: seeds"):
        run_sweep(_spec(seeds=(0, 1)), tmp_path / "s", workers=1, progress=False, resume=True)


def test_a_run_that_raises_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    monkeypatch.setitem(CONTROLLERS, "flaky", "tests.sweep_helpers:FlakyController")
    spec = _spec(grid=(("flaky.fail_at_step", (-1, 5)),), controllers=("flaky",))
    rows = run_sweep(spec, tmp_path / "s", workers=1, progress=False).ordered_rows()
    assert [r["status"] for r in rows] == ["ok"] * 3 + ["failed"] * 3
    assert "told to fail at step 5" in rows[-1]["error"]
    agg = json.loads((tmp_path / "s" / "aggregate.json").read_text())
    assert [(a["n"], a["failed"]) for a in agg] == [(3, 0), (0, 3)]
    # resume skips every recorded row; --retry-failed runs the failed ones again, no duplicates
    again = run_sweep(spec, tmp_path / "s", workers=1, progress=False, resume=True)
    assert len(again.ordered_rows()) == 6
    retried = run_sweep(spec, tmp_path / "s", workers=1, progress=False, resume=True,
                        retry_failed=True)
    lines = read_rows(tmp_path / "s" / "runs.jsonl")
    assert len(lines) == 6 == len({r["task_id"] for r in lines})
    assert len(retried.ordered_rows()) == 6


def test_a_killed_sweep_resumes_with_no_duplicate_and_no_missing_row(tmp_path):
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "tracking", "sweep", "--seeds", "0-299", "--workers", "1",
           "--out", str(out), "--no-progress"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:
        if (out / "runs.jsonl").exists() and len(read_rows(out / "runs.jsonl")) >= 10:
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    done_before = len(read_rows(out / "runs.jsonl"))
    assert 10 <= done_before < 300, "the sweep was not stopped part-way"
    res = subprocess.run([*cmd, "--resume"], env=env, cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    rows = read_rows(out / "runs.jsonl")
    assert len(rows) == 300 and {r["seed"] for r in rows} == set(range(300))
    csv_lines = (out / "runs.csv").read_text().strip().splitlines()
    assert len(csv_lines) == 301


def test_local_pool_and_ray_give_identical_rows(tmp_path):
    spec = _spec()
    local = run_sweep(spec, tmp_path / "local", workers=2, progress=False).ordered_rows()
    inproc = run_sweep(spec, tmp_path / "inproc", workers=1, progress=False).ordered_rows()
    ray_rows = run_sweep(spec, tmp_path / "ray", backend="ray", workers=2,
                         progress=False).ordered_rows()
    assert len(local) == 6
    assert _strip(local) == _strip(ray_rows) == _strip(inproc)


def test_report_writes_a_table_and_figures(tmp_path, cli):
    run_sweep(_spec(controllers=("baseline",)), tmp_path / "s", workers=1, progress=False)
    code, out, _ = cli("report", tmp_path / "s")
    assert code == 0
    md = (tmp_path / "s" / "report" / "report.md").read_text()
    assert "| baseline.k_v | controller |" in md and "± " in md
    png = tmp_path / "s" / "report" / "tracking_error_vs_baseline.k_v.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 10_000
    code, _, err = cli("report", tmp_path / "s")
    assert code == 2 and "--force" in err


def test_sweep_cli_rejects_bad_keys_before_running(cli, tmp_path):
    code, _, err = cli("sweep", "--grid", "cost.q=1,-1", "--out", tmp_path / "x")
    assert code == 2 and "cost.q" in err and "> 0" in err
    assert not (tmp_path / "x").exists()
    code, _, err = cli("sweep", "--grid", "nope.k=1", "--out", tmp_path / "x")
    assert code == 2 and "unknown key" in err


def test_report_keeps_zero_means_and_picks_the_best_by_the_metrics_direction():
    from tracking.experiments.sweep.report import best_record

    def rec(name, mean):
        return {"name": name, "metrics": {"collisions": {"mean": mean, "ci95": None},
                                          "min_clearance": {"mean": mean, "ci95": None}}}

    recs = [rec("none", None), rec("zero", 0.0), rec("some", 2.0)]
    assert best_record(recs, "collisions")["name"] == "zero"
    assert best_record(recs, "min_clearance")["name"] == "some"


@pytest.mark.parametrize("spec_text", ['{"grid": 5}', "[1]", '{"grid": [["cost.q"]]}'])
def test_report_on_a_damaged_sweep_file_is_one_clear_error(cli, tmp_path, spec_text):
    (tmp_path / "sweep.json").write_text(spec_text)
    (tmp_path / "runs.jsonl").write_text('{"task_id": "x"}\n')
    code, _, err = cli("report", tmp_path)
    assert code == 2 and err.count("\n") == 1 and "not a sweep definition" in err


def test_sweep_checks_what_only_the_plant_can_before_running(cli, tmp_path):
    code, _, err = cli("sweep", "--sims", "mujoco", "--grid", "mujoco.timestep=0.003",
                       "--out", tmp_path / "x", "--no-progress")
    assert code == 2 and "not a whole number of physics steps" in err
    assert not (tmp_path / "x").exists()


def _loopback(ip: str) -> bool:
    import ipaddress

    addr = ipaddress.ip_address(ip.split("%")[0])
    if getattr(addr, "ipv4_mapped", None) is not None:
        addr = addr.ipv4_mapped
    return addr.is_loopback


def _watch_sockets(proc: subprocess.Popen, timeout: float = 240) -> dict[str, set]:
    """Sample the listening (TCP) and bound (UDP) sockets of ``proc``'s process tree
    until it exits: {process name: {(ip, port)}}."""
    import psutil

    seen: dict[str, set] = {}
    root = psutil.Process(proc.pid)
    deadline = time.time() + timeout
    while proc.poll() is None and time.time() < deadline:
        try:
            tree = [root, *root.children(recursive=True)]
        except psutil.Error:
            break
        for p in tree:
            try:
                conns = p.net_connections(kind="inet")
                name = p.name()
            except psutil.Error:
                continue
            for c in conns:
                if c.laddr and (c.status == psutil.CONN_LISTEN or c.type == 2):
                    seen.setdefault(name, set()).add((c.laddr.ip, c.laddr.port))
        time.sleep(0.1)
    return seen


def test_a_local_ray_sweep_listens_on_loopback_only(tmp_path):
    cmd = [sys.executable, "-m", "tracking", "sweep", "--backend", "ray", "--workers", "2",
           "--seeds", "0-3", "--set", "time.duration=10", "--out", str(tmp_path / "s"),
           "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
    proc = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    seen = _watch_sockets(proc)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "gcs_server" in seen and "raylet" in seen, f"Ray's servers never seen: {seen}"
    outside = {name: sorted(a for a in addrs if not _loopback(a[0]))
               for name, addrs in seen.items()}
    assert not any(outside.values()), f"listening outside loopback: {outside}"
    assert len(read_rows(tmp_path / "s" / "runs.jsonl")) == 4


def test_ray_imported_before_the_sweep_is_refused_rather_than_exposed(tmp_path):
    # A process that imported Ray in cluster mode (Ray's default on Linux) cannot have a
    # loopback-only local instance: the sweep refuses in one line and starts no Ray at all.
    code = ("import ray, sys\n"
            "from tracking.interfaces.cli import main\n"
            f"sys.exit(main(['sweep', '--backend', 'ray', '--out', {str(tmp_path / 's')!r},"
            " '--quiet']))\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = _watch_sockets(proc)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and err.count("\n") == 1 and "loopback" in err, err
    assert not seen, f"Ray was started: {seen}"


def test_runs_jsonl_drops_only_a_torn_last_line(tmp_path):
    path = tmp_path / "runs.jsonl"
    good = '{"task_id": "a", "seed": 0}\n{"task_id": "b", "seed": 1}\n'
    path.write_text(good + '{"task_id": "c", "se')  # a writer killed mid-line
    assert [r["task_id"] for r in read_rows(path)] == ["a", "b"]
    path.write_text(good + '{"task_id": "c", "seed": 2}')  # complete, just no newline
    assert [r["task_id"] for r in read_rows(path)] == ["a", "b", "c"]
    path.write_text('{"task_id": "a"}\nnot json\n{"task_id": "b"}\n')
    with pytest.raises(UserError, match=r"runs.jsonl: line 2: not a JSON row"):
        read_rows(path)
    path.write_text('{"task_id": "a"}\n[1, 2]\n')
    with pytest.raises(UserError, match=r"line 2: not a run row"):
        read_rows(path)


def test_resume_of_a_damaged_sweep_is_one_line_and_says_what_it_skipped(cli, tmp_path):
    args = ["sweep", "--seeds", "0-2", "--set", "time.duration=5", "--out", tmp_path / "s",
            "--quiet"]
    assert cli(*args)[0] == 0
    code, _, err = cli(*args[:-1], "--resume")
    assert code == 0 and "skipping 3 of 3 runs already recorded, 0 to run" in err
    jsonl = tmp_path / "s" / "runs.jsonl"
    lines = jsonl.read_text().splitlines(keepends=True)
    jsonl.write_text(lines[0] + "{garbage\n" + "".join(lines[1:]))
    code, _, err = cli(*args, "--resume")
    assert code == 2 and err.count("\n") == 1 and "runs.jsonl: line 2" in err


def test_report_legend_names_each_other_key_with_its_value():
    from tracking.experiments.sweep.report import legend_label

    assert legend_label("cec / kinematic", ["cost.R", "cost.q"], [1, 10]) == \
        "cec / kinematic (cost.R = 1, cost.q = 10)"
    assert legend_label("cec / kinematic", [], []) == "cec / kinematic"


def test_safety_options_are_not_reported_unused(cli, tmp_path):
    code, _, err = cli("sweep", "--controllers", "baseline", "--sims", "kinematic",
                       "--seeds", "0", "--set", "time.duration=2", "--set", "safety.filter=true",
                       "--out", tmp_path / "s", "--quiet")
    assert code == 0, err
    assert "not used" not in err
