"""``tracking compare``: real runs of the real controllers, a real MP4 read back by pixels,
and the figures checked against separate ``tracking run`` calls."""

import json
import math
import os

import imageio.v3 as iio
import numpy as np
import pytest

from tracking.experiments.sweep.store import mean_ci
from tracking.output.compare import PALETTE
from tracking.output.render import VideoOptions
from tracking.problem.scenario import load_scenario

SHORT = ["--set", "time.duration=10"]
# A small GPI grid of the default scenario, solved in a few seconds (tests/test_gpi.py SMALL).
GPI_SMALL = ["--set", "gpi.n_xy=15", "--set", "gpi.xy_center_spacing=0.08",
             "--set", "gpi.n_theta=12", "--set", "gpi.theta_center_spacing=0.3",
             "--set", "gpi.n_v=5", "--set", "gpi.n_w=7"]
THREE = ["--controllers", "cec,gpi,baseline"]
REFERENCE_BLUE = np.array([0.15, 0.35, 0.95]) * 255


@pytest.fixture(scope="module", autouse=True)
def gpi_cache(tmp_path_factory):
    """One GPI solve for the module, cached in a folder of its own."""
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(tmp_path_factory.mktemp("cache"))
    yield
    if old is None:
        os.environ.pop("XDG_CACHE_HOME")
    else:
        os.environ["XDG_CACHE_HOME"] = old


def near(frame: np.ndarray, rgb, tol: float = 60.0) -> np.ndarray:
    """Pixels of ``frame`` within ``tol`` of the colour ``rgb`` (0..255)."""
    return np.linalg.norm(frame.astype(float) - np.asarray(rgb, float), axis=-1) < tol


def test_palette_is_far_from_the_reference_blue_and_from_itself():
    rgb = np.array(PALETTE) * 255
    assert np.linalg.norm(rgb - REFERENCE_BLUE, axis=1).min() > 120
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(rgb) for b in rgb[i + 1:]]
    assert min(gaps) > 120


def test_video_shows_three_robots_with_their_trails(cli, tmp_path):
    video = tmp_path / "v.mp4"
    code, out, err = cli("compare", *THREE, *SHORT, *GPI_SMALL, "--video", video,
                         "--set", "video.fps=10", "--plot", tmp_path / "p.png")
    assert code == 0, err
    frames = iio.imread(video)
    assert len(frames) == VideoOptions(fps=10).frame_count(10.0) == 26
    late, early = frames[-2], frames[1]
    iio.imwrite(tmp_path / "late.png", late)
    body = late[:, 200:]  # right of the legend in the top-left corner
    counts = [int(near(body, np.array(c) * 255).sum()) for c in PALETTE[:3]]
    grown = [int(near(late[:, 200:], np.array(c) * 255).sum()
                 - near(early[:, 200:], np.array(c) * 255).sum()) for c in PALETTE[:3]]
    assert min(counts) > 150, counts  # three colours, each a trail's worth of pixels
    assert min(grown) > 100, grown  # each trail grew over the run
    assert int(near(late, REFERENCE_BLUE).sum()) > 200  # the reference path
    for c in PALETTE[:3]:  # the reference's pixels are not counted as any robot's
        assert not (near(late, REFERENCE_BLUE) & near(late, np.array(c) * 255)).any()
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert "| cec |" in out and "| gpi |" in out and "| baseline |" in out


def test_each_robot_is_drawn_in_its_colour_where_it_is(tmp_path):
    """Three robots at known poses, no trails: its colour at each robot's pixel."""
    from tracking.output.compare_video import CompareRecorder

    sc = load_scenario("lissajous")
    poses = [np.array([-1.0, -0.5, 0.0]), np.array([0.0, 0.8, 1.0]),
             np.array([1.2, -0.9, 2.0])]
    options = VideoOptions(trail=False)
    with CompareRecorder(tmp_path / "r.mp4", sc, ["a", "b", "c"], options) as rec:
        frame = rec.frame_poses(poses, 0.0)
        cam = rec.model.camera("top").id
        cx, cy, height = rec.data.cam_xpos[cam]
        scale = (options.height / 2) / ((height - 0.05) * math.tan(
            math.radians(rec.model.cam_fovy[cam]) / 2))
    for pose, colour in zip(poses, PALETTE, strict=False):
        u = int(round(options.width / 2 + (pose[0] - cx) * scale))
        v = int(round(options.height / 2 - (pose[1] - cy) * scale))
        window = frame[v - 6:v + 7, u - 6:u + 7]
        assert near(window, np.array(colour) * 255, 50).sum() >= 8, (pose, colour)
        others = [c for c in PALETTE[:3] if c != colour]
        assert all(near(window, np.array(c) * 255, 50).sum() == 0 for c in others)


def test_metrics_equal_separate_runs_and_seeds_give_cis(cli, tmp_path):
    table = tmp_path / "t.json"
    code, out, err = cli("compare", *THREE, *SHORT, *GPI_SMALL, "--seeds", "0-2",
                         "--json", table, "--md", tmp_path / "t.md", "--quiet")
    assert code == 0, err
    assert out == ""  # --quiet
    data = json.loads(table.read_text())
    assert data["seeds"] == [0, 1, 2] and data["controllers"] == ["cec", "gpi", "baseline"]
    runs = {(r["controller"], r["seed"]): r for r in data["runs"]}
    for (name, s), row in runs.items():
        code, _, err = cli("run", "--controller", name, "--seed", s, *SHORT, *GPI_SMALL,
                           "--json", tmp_path / f"{name}{s}.json", "--quiet")
        assert code == 0, err
        alone = json.loads((tmp_path / f"{name}{s}.json").read_text())
        timing = row["metrics"].pop("step_time_ms")
        alone["metrics"].pop("step_time_ms")
        assert row["metrics"] == alone["metrics"]  # exact: same floats, to the last digit
        assert row["counters"] == alone["counters"]
        assert set(timing) >= {"median", "p99"}
    summary = {rec["controller"]: rec for rec in data["summary"]}
    for name in ("cec", "gpi", "baseline"):
        stat = summary[name]["metrics"]["tracking_error"]
        values = [runs[(name, s)]["metrics"]["tracking_error"] for s in (0, 1, 2)]
        assert summary[name]["n"] == 3
        assert stat == mean_ci(values) and stat["ci95"] > 0
    assert "recoveries" in summary["gpi"]["counters"]
    md = (tmp_path / "t.md").read_text()
    assert md.count(" ± ") >= 3 * 8 and "| gpi | kinematic | on | 3 |" in md


def test_json_to_stdout_keeps_the_table_on_stderr(cli):
    code, out, err = cli("compare", "--controllers", "baseline,cec", *SHORT, "--json", "-")
    assert code == 0, err
    data = json.loads(out)
    assert [r["controller"] for r in data["summary"]] == ["baseline", "cec"]
    assert "| baseline |" in err


def test_outputs_are_not_overwritten_without_force(cli, tmp_path):
    precious = tmp_path / "t.md"
    precious.write_text("precious")
    code, out, err = cli("compare", "--controllers", "baseline", *SHORT, "--md", precious)
    assert code == 2 and "file exists" in err and len(err.strip().splitlines()) == 1
    assert precious.read_text() == "precious" and out == ""
    code, out, err = cli("compare", "--controllers", "baseline", *SHORT, "--md", precious,
                         "--force", "--quiet")
    assert code == 0 and precious.read_text().startswith("| controller |")


@pytest.mark.parametrize("names, says", [
    ("baseline,nope", "--controllers nope: unknown controller 'nope'"),
    ("cec,cec", "'cec' is given twice"),
    (",", "give at least one controller name"),
])
def test_bad_controllers_are_one_line(cli, tmp_path, names, says):
    code, out, err = cli("compare", "--controllers", names, "--json", tmp_path / "r.json")
    assert code == 2 and says in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "r.json").exists()


def test_seed_and_seeds_are_exclusive_and_seeds_are_checked(cli):
    code, _, err = cli("compare", "--controllers", "baseline", "--seed", "1", "--seeds", "0-2")
    assert code == 2 and "not allowed with" in err
    code, _, err = cli("compare", "--controllers", "baseline", "--seeds", "3-1")
    assert code == 2 and "reversed" in err and len(err.strip().splitlines()) == 1
