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
    (("--controller", "magic"), "invalid choice"),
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
