"""Output files: ordinary files replaced atomically, streams written in place and never
replaced, paths the tool cannot use refused in one line, strict JSON."""

import json
import os
import stat
import threading

import pytest

from tracking.core.files import atomic_output, nulled_non_finite

SHORT = ["--set", "time.duration=5", "--no-noise"]


def _strict(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_json_to_dev_null_leaves_the_device_a_device(cli):
    code, _, err = cli("run", *SHORT, "--json", "/dev/null", "--force", "--quiet")
    assert code == 0, err
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_json_to_a_fifo_is_written_through_it_and_the_fifo_stays(cli, tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = {}
    reader = threading.Thread(target=lambda: got.update(text=fifo.read_text()))
    reader.start()
    code, _, err = cli("run", *SHORT, "--json", fifo, "--quiet")  # no --force needed
    reader.join(timeout=60)
    assert code == 0, err
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert _strict(got["text"])["steps"] == 10


def test_json_dash_is_stdout_and_the_summary_moves_to_stderr(cli):
    code, out, err = cli("run", *SHORT, "--json", "-")
    assert code == 0
    assert _strict(out)["steps"] == 10
    assert "tracking_error" in err


def test_a_path_through_proc_is_written_in_place(cli, tmp_path):
    # /dev/stdout and /dev/fd/N are links into /proc: write through them, never replace them
    target = tmp_path / "result.json"
    with open(target, "w") as fh:
        link = f"/proc/self/fd/{fh.fileno()}"
        code, _, err = cli("run", *SHORT, "--json", link, "--quiet")
    assert code == 0, err
    assert _strict(target.read_text())["steps"] == 10
    assert not list(tmp_path.glob(".*"))  # no temporary file beside the target


def test_a_symbolic_link_is_followed_and_kept(cli, tmp_path):
    real, link = tmp_path / "real.json", tmp_path / "link.json"
    real.write_text("{}")
    link.symlink_to(real)
    code, _, err = cli("run", *SHORT, "--json", link, "--force", "--quiet")
    assert code == 0, err
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert _strict(real.read_text())["steps"] == 10


def test_a_path_the_tool_cannot_write_is_one_line_before_any_work(cli):
    code, out, err = cli("run", "--json", "/proc/version", "--force")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "/proc/version" in err and "Traceback" not in err


def test_a_folder_is_refused(cli, tmp_path):
    code, _, err = cli("run", "--json", tmp_path, "--force")
    assert code == 2 and "is a directory" in err


def test_a_missing_folder_is_created_and_said(cli, tmp_path):
    out = tmp_path / "new" / "deeper" / "r.json"
    code, _, err = cli("run", *SHORT, "--json", out)
    assert code == 0
    assert f"created the folder {out.parent} for --json" in err
    assert _strict(out.read_text())["steps"] == 10
    quiet = tmp_path / "other" / "r.json"
    code, stdout, err = cli("run", *SHORT, "--json", quiet, "--quiet")
    assert code == 0 and quiet.exists() and stdout == "" and err == ""


def test_result_files_are_strict_json_with_non_finite_figures_as_null(cli, tmp_path):
    from tracking.controllers import make_controller
    from tracking.core.files import write_json_atomic
    from tracking.experiments.run import run
    from tracking.plants import make_simulator
    from tracking.problem.scenario import load_scenario

    sc = load_scenario("lissajous", {"time.duration": 5.0})
    result = run(sc, make_simulator("kinematic", sc, noise=False), make_controller("baseline"))
    result.metrics["cost"] = float("inf")
    result.metrics["step_time_ms"]["p99"] = float("nan")
    path = tmp_path / "r.json"
    write_json_atomic(path, result.to_json())
    data = _strict(path.read_text())
    assert data["metrics"]["cost"] is None and data["metrics"]["step_time_ms"]["p99"] is None
    assert data["non_finite"] == ["metrics.cost", "metrics.step_time_ms.p99"]
    assert data["metrics"]["tracking_error"] == pytest.approx(result.metrics["tracking_error"])
    write_json_atomic(path, {"x": [1.0, float("-inf")]})  # any JSON we write is strict
    assert _strict(path.read_text()) == {"x": [1.0, None]}
    assert nulled_non_finite({"a": [float("nan")]}) == ({"a": [None]}, ["a[0]"])


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "keep.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(path) as fh:
        fh.write("new")
        raise RuntimeError("stop")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


def test_exclusive_lets_one_process_in_at_a_time(tmp_path):
    """Two processes in ``exclusive`` on the same lock: their blocks do not overlap."""
    import subprocess
    import sys

    code = ("import sys, time\nfrom tracking.core.files import exclusive\n"
            "with exclusive(sys.argv[1]):\n    a = time.time(); time.sleep(0.6); b = time.time()\n"
            "print(a, b)\n")
    lock = tmp_path / "x.lock"
    procs = [subprocess.Popen([sys.executable, "-c", code, str(lock)], stdout=subprocess.PIPE,
                              text=True) for _ in range(2)]
    spans = sorted(tuple(map(float, p.communicate(timeout=60)[0].split())) for p in procs)
    assert all(p.returncode == 0 for p in procs)
    assert spans[1][0] >= spans[0][1] - 1e-3  # the second began after the first ended
