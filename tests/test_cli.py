"""The ``tracking`` command line: result files, plots, --set, and clean errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

DOCUMENTED_METRICS = {"tracking_error", "seed_error", "position_rmse", "max_position_error",
                "heading_rmse", "min_clearance", "collisions", "cost", "step_time_ms",
                "solver_failures"}


def test_run_writes_the_result_file_of_the_spec(cli, tmp_path):
    out = tmp_path / "r.json"
    code, stdout, _ = cli("run", "--controller", "baseline", "--no-noise", "--json", out)
    assert code == 0 and "tracking_error" in stdout
    data = json.loads(out.read_text())
    for key, typ in [("scenario", str), ("controller", str), ("sim", str), ("noise", bool),
                     ("seed", int), ("steps", int), ("metrics", dict)]:
        assert isinstance(data[key], typ), key
    assert (data["scenario"], data["controller"], data["sim"]) == ("lissajous", "baseline",
                                                                   "kinematic")
    assert data["noise"] is False and data["steps"] == 240
    m = data["metrics"]
    assert DOCUMENTED_METRICS <= set(m)
    assert set(m["step_time_ms"]) == {"mean", "median", "p99", "max"}
    assert isinstance(m["collisions"], int) and isinstance(m["solver_failures"], int)
    assert m["tracking_error"] == pytest.approx(278.2, rel=0.01)
    assert m["seed_error"] == pytest.approx(192.8, rel=0.01)


def test_same_seed_gives_identical_json_metrics_and_other_seeds_differ(cli, tmp_path):
    paths = [tmp_path / f"{i}.json" for i in range(3)]
    for path, seed in zip(paths, [5, 5, 6], strict=True):
        assert cli("run", "--noise", "--seed", seed, "--json", path)[0] == 0
    a, b, c = (json.loads(p.read_text())["metrics"] for p in paths)
    for m in (a, b, c):
        del m["step_time_ms"]
    assert a == b and a != c


def test_set_overrides_reach_the_scenario_and_the_controller(cli, tmp_path):
    base, tuned = tmp_path / "a.json", tmp_path / "b.json"
    cli("run", "--no-noise", "--json", base)
    cli("run", "--no-noise", "--set", "baseline.k_v=0.8", "--set", "time.duration=60",
        "--json", tuned)
    a, b = json.loads(base.read_text()), json.loads(tuned.read_text())
    assert b["steps"] == 120 and a["steps"] == 240
    assert b["metrics"]["tracking_error"] != a["metrics"]["tracking_error"]


@pytest.mark.parametrize("args, words", [
    (("--set", "baseline.k_x=1"), "baseline.k_x: unknown option"),
    (("--set", "baseline.k_v=fast"), "baseline.k_v: must be a number"),
    (("--set", "baseline.k_v=-1"), "baseline.k_v: must be >= 0"),
    (("--set", "nothing.here=1"), "unknown key"),
    (("--set", "novalue"), "expected KEY=VALUE"),
    (("--controller", "magic"), "unknown controller 'magic' (installed: baseline, cec, gpi"),
    (("--plot", "out.txt"), ".png, .pdf or .svg"),
    (("--seed", "-1"), "--seed: must be >= 0"),
    (("--set", "baseline.k_w=nan"), "baseline.k_w: must be a finite number"),
    (("--set", "cec.horizn=5"), "cec.horizn: unknown option"),  # checked though unused
    (("--set", "video.camera=side"), "video.camera: must be one of"),
    (("--set", "time.dt=1e-300"), "more than 10,000,000"),
    (("--json", "same.png", "--plot", "same.png"), "the same file as --json"),
    (("--controller", "gpi", "--policy", "a.npz", "--set", "gpi.policy=b.npz"),
     "name different files"),
])
def test_bad_options_exit_2_with_one_line(cli, tmp_path, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    code, out, err = cli("run", *args)
    assert code == 2
    assert err.count("\n") == 1 and words in err, err


def test_existing_outputs_are_never_overwritten_without_force(cli, tmp_path):
    out = tmp_path / "r.json"
    out.write_text("precious")
    code, _, err = cli("run", "--json", out)
    assert code == 2 and "file exists" in err and "--force" in err
    assert out.read_text() == "precious"
    assert cli("run", "--json", out, "--force")[0] == 0
    assert json.loads(out.read_text())["controller"] == "baseline"


def test_plot_writes_a_png_with_content(cli, tmp_path):
    png = tmp_path / "fig" / "run.png"
    code, _, _ = cli("run", "--no-noise", "--plot", png)
    assert code == 0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.shape[0] > 600 and img.shape[1] > 600 and img[..., :3].std() > 0.05


def test_scenarios_lists_the_builtins(cli):
    code, out, _ = cli("scenarios")
    assert code == 0 and "lissajous" in out and "circle" in out and "100 steps" in out


def test_help_is_available_for_every_command(cli):
    for args in (["--help"], ["run", "--help"], ["scenarios", "--help"], ["bench", "--help"]):
        code, out, _ = cli(*args)
        assert code == 0 and "usage" in out


def test_console_errors_carry_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[cost]\nq = -3\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "tracking", "run", "--scenario", str(bad)],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"tracking run: error: {bad}: cost.q: must be > 0, got -3"
    assert proc.stdout == ""


def test_an_output_folder_that_cannot_be_made_is_refused_before_the_run(cli, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code, out, err = cli("run", "--json", blocker / "sub" / "r.json")
    assert code == 2 and "cannot create the folder" in err and out == ""


def test_a_csv_path_given_with_set_is_relative_to_the_working_folder(cli, tmp_path,
                                                                      monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.csv").write_text("t,x,y\n0,1.5,0\n10,1.5,1\n")
    out = tmp_path / "r.json"
    code, _, err = cli("run", "--set", "reference.kind=csv", "--set", "reference.path=mine.csv",
                       "--set", "time.duration=5", "--quiet", "--json", out)
    assert code == 0, err
    code, _, err = cli("run", "--set", "reference.kind=csv", "--set", "reference.path=no.csv")
    assert code == 2 and str(tmp_path / "no.csv") in err


def test_a_mujoco_start_where_the_chassis_does_not_fit_is_refused(cli):
    code, _, err = cli("run", "--sim", "mujoco", "--set", "robot.start=[2.95, 0.0, 1.57]")
    assert code == 2 and "robot.start" in err and "chassis does not fit" in err


def test_options_of_a_component_not_in_use_are_a_one_line_warning(cli):
    code, _, err = cli("run", "--set", "time.duration=5", "--set", "cec.horizon=15",
                       "--set", "video.fps=10", "--quiet")
    assert code == 0
    lines = err.strip().splitlines()
    assert len(lines) == 2
    assert "warning" in lines[0] and "cec.horizon" in lines[0]
    assert "--controller baseline" in lines[0]
    assert "video.fps" in lines[1] and "no --video" in lines[1]
    code, _, err = cli("run", "--set", "time.duration=5", "--set", "baseline.k_v=0.5",
                       "--quiet")
    assert code == 0 and err == ""


def test_sweep_warns_of_options_for_controllers_it_does_not_run(cli, tmp_path):
    code, _, err = cli("sweep", "--grid", "cec.margin=0.1,0.2", "--set", "time.duration=5",
                       "--out", tmp_path / "s", "--quiet")
    assert code == 0
    assert err.count("\n") == 1 and "cec.margin" in err and "--controllers baseline" in err


def test_a_mistyped_option_names_the_sub_command(cli):
    code, _, err = cli("run", "--controler", "cec")
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("tracking run: error: unrecognized arguments: --controler")
    code, _, err = cli("gpi", "solve", "--out", "p.npz", "--bogus")
    assert code == 2 and err.startswith("tracking gpi solve: error: unrecognized arguments")


def test_the_summary_names_the_values_set_on_the_scenario(cli):
    code, out, _ = cli("run", "--set", "reference.kind=circle", "--set", "time.duration=5")
    assert code == 0
    assert out.splitlines()[0].startswith(
        "baseline on lissajous with reference.kind=circle time.duration=5 (kinematic")


def test_sweep_help_reads_95_percent(cli):
    code, out, _ = cli("sweep", "--help")
    assert code == 0 and "95% CI" in out and "%%" not in out


def _on_a_terminal(args: list[str], tmp_path) -> str:
    """Run ``tracking ARGS`` with stderr on a pseudo-terminal; return what it showed."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    env = dict(os.environ, PYTHONPATH=str(ROOT), XDG_CACHE_HOME=str(tmp_path / "cache"))
    proc = subprocess.Popen([sys.executable, "-m", "tracking", *args], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # the terminal closed with the process
            break
        if not data:
            break
        chunks.append(data)
    proc.wait(timeout=120)
    os.close(master)
    assert proc.returncode == 0, b"".join(chunks)
    return b"".join(chunks).decode(errors="replace")


def test_progress_shows_on_a_terminal_by_default_and_quiet_silences_it(tmp_path):
    shown = _on_a_terminal(["run", "--set", "time.duration=20"], tmp_path)
    assert "baseline/kinematic" in shown and "/40 [" in shown  # tqdm's bar
    assert _on_a_terminal(["run", "--set", "time.duration=20", "--quiet"], tmp_path) == ""
    # not a terminal: no bar unless asked for
    code = subprocess.run([sys.executable, "-m", "tracking", "run", "--set",
                           "time.duration=20"], cwd=tmp_path, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=120)
    assert code.returncode == 0 and code.stderr == ""


def test_gpi_says_when_it_solves_and_where_it_caches(tmp_path):
    tiny = ["--set", "gpi.n_xy=5", "--set", "gpi.xy_half_width=1.0",
            "--set", "gpi.xy_center_spacing=0.3", "--set", "gpi.n_theta=6",
            "--set", "gpi.theta_center_spacing=0.8", "--set", "gpi.n_v=2", "--set", "gpi.n_w=3",
            "--set", "time.duration=10", "--controller", "gpi"]
    shown = _on_a_terminal(["run", *tiny], tmp_path)
    line = next(x for x in shown.splitlines() if "gpi: solving the policy" in x)
    cached = list((tmp_path / "cache" / "tracking" / "gpi").glob("*.npz"))
    assert len(cached) == 1 and str(cached[0]) in line
    assert "gpi solve" in shown  # the solver's bar
    again = _on_a_terminal(["run", *tiny], tmp_path)  # from the cache: nothing to say
    assert "solving" not in again
    (cached[0]).unlink()
    assert _on_a_terminal(["run", *tiny, "--quiet"], tmp_path) == ""
    assert cached[0].exists()


def test_mujoco_facts_help_prints_usage_and_measures_nothing():
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "mujoco_facts.py"), "--help"],
                          capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert proc.returncode == 0 and proc.stdout.startswith("usage: mujoco_facts.py")
    assert "Re-measure the modelling facts" in proc.stdout
    assert "median" not in proc.stdout and "pitch" not in proc.stdout.lower()
