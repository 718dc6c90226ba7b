"""Offscreen videos: real EGL/OSMesa rendering, real H.264 files read back."""

import json
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from tracking.core.errors import OptionError
from tracking.interfaces.cli import main
from tracking.output.render import VideoOptions, VideoRecorder
from tracking.plants._mujoco import mujoco
from tracking.problem.scenario import load_scenario

SMALL = ["--set", "video.width=320", "--set", "video.height=240"]
REPO = Path(__file__).resolve().parent.parent


def _blue_pixels(frame):
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return int(np.count_nonzero((b > 170) & (r < 120) & (g < 150)))


def _orange_pixels(frame):
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return int(np.count_nonzero((r > 200) & (g > 80) & (g < 170) & (b < 80)))


def test_mujoco_run_writes_result_and_a_video_with_the_expected_frames(tmp_path, capsys):
    out_json, out_mp4 = tmp_path / "r.json", tmp_path / "v.mp4"
    code = main(["run", "--sim", "mujoco", "--controller", "baseline", "--json", str(out_json),
                 "--video", str(out_mp4), *SMALL, "--set", "video.fps=10",
                 "--set", "video.speed=8"])
    assert code == 0
    result = json.loads(out_json.read_text())
    assert result["sim"] == "mujoco" and result["steps"] == 240
    frames = iio.imread(out_mp4)
    expected = VideoOptions(fps=10, speed=8).frame_count(120.0)
    assert expected == 151
    assert frames.shape == (expected, 240, 320, 3)
    assert frames.std() > 20  # not blank
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 1  # it moves
    assert _blue_pixels(frames[0]) > 200  # the reference path
    assert _orange_pixels(frames[-1]) > _orange_pixels(frames[0]) + 100  # the trail grew
    assert not list(tmp_path.glob(".*"))  # no temporary file left


def test_kinematic_run_is_filmed_by_replaying_its_poses(tmp_path):
    out = tmp_path / "k.mp4"
    code = main(["run", "--sim", "kinematic", "--video", str(out), *SMALL,
                 "--set", "time.duration=20", "--set", "video.fps=5", "--set", "video.speed=2",
                 "--quiet"])
    assert code == 0
    frames = iio.imread(out)
    assert len(frames) == VideoOptions(fps=5, speed=2).frame_count(20.0) == 51
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 1


def test_video_is_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "v.mp4"
    out.write_bytes(b"precious")
    assert main(["run", "--video", str(out), "--quiet"]) == 2
    assert "file exists" in capsys.readouterr().err
    assert out.read_bytes() == b"precious"


def test_video_needs_an_mp4_name(tmp_path, capsys):
    assert main(["run", "--video", str(tmp_path / "v.avi")]) == 2
    assert ".mp4" in capsys.readouterr().err


def test_bad_video_option_is_one_line_naming_the_key(tmp_path, capsys):
    assert main(["run", "--video", str(tmp_path / "v.mp4"), "--set", "video.width=641"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "video.width" in err[0]
    assert not (tmp_path / "v.mp4").exists()
    with pytest.raises(OptionError):
        VideoOptions(camera="side")  # type: ignore[arg-type]


def test_broken_gl_backend_is_one_clear_line(tmp_path):
    env = {**os.environ, "MUJOCO_GL": "no-such-backend"}
    proc = subprocess.run(
        [sys.executable, "-m", "tracking", "run", "--sim", "mujoco", "--video",
         str(tmp_path / "v.mp4")], cwd=REPO, env=env, capture_output=True, text=True,
        timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for word in ("MUJOCO_GL", "egl", "osmesa", "libosmesa6", "libegl1"):
        assert word in lines[0]
    assert "Traceback" not in proc.stderr


def test_unfinished_video_is_removed_and_renderer_released(tmp_path):
    sc = load_scenario("lissajous")
    path = tmp_path / "v.mp4"
    rec = VideoRecorder(path, sc, VideoOptions(width=160, height=120))
    data = mujoco.MjData(rec.model)
    mujoco.mj_forward(rec.model, data)
    rec.frame(data, 0.0)
    rec.close()
    assert rec.renderer is None
    assert not path.exists() and not list(tmp_path.iterdir())
    rec.close()  # closing twice is harmless


def test_decorations_are_drawn_on_the_frame(tmp_path):
    sc = load_scenario("lissajous")
    shown = {}
    for trail in (True, False):
        with VideoRecorder(tmp_path / f"{trail}.mp4", sc,
                           VideoOptions(width=320, height=240, trail=trail)) as rec:
            data = mujoco.MjData(rec.model)
            mujoco.mj_forward(rec.model, data)
            shown[trail] = rec.frame(data, 0.0)
    assert _blue_pixels(shown[True]) > 200
    assert _blue_pixels(shown[False]) < 20


@pytest.mark.parametrize("camera", ["overview", "follow"])
def test_other_cameras_render_a_different_view(tmp_path, camera):
    sc = load_scenario("lissajous")
    frames = {}
    for cam in ("top", camera):
        with VideoRecorder(tmp_path / f"{cam}.mp4", sc,
                           VideoOptions(width=160, height=120, camera=cam)) as rec:
            data = mujoco.MjData(rec.model)
            mujoco.mj_forward(rec.model, data)
            frames[cam] = rec.frame(data, 0.0).astype(int)
    assert frames[camera].std() > 10
    assert np.abs(frames[camera] - frames["top"]).mean() > 5


def test_bench_mujoco_prints_and_writes_its_figures(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "mujoco", "--episodes", "1", "--frames", "5", "--width", "160",
                 "--height", "120", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "real time" in text and "frames/s" in text
    figures = json.loads(out.read_text())
    assert figures["real_time_factor"] > 0 and figures["render"]["fps"] > 0


def _rendered_at(scenario, options, pose, t):
    """The frame a recorder draws for the robot at ``pose`` and time ``t`` with the full
    physics pipeline (mj_forward), as the MuJoCo plant's frames are."""
    from tracking.plants.world import BASE_JOINT, yaw_quat

    with VideoRecorder(REPO / "unused.mp4", scenario, options) as rec:
        data = mujoco.MjData(rec.model)
        adr = int(rec.model.jnt_qposadr[rec.model.joint(BASE_JOINT).id])
        data.qpos[adr:adr + 2] = pose[:2]
        data.qpos[adr + 3:adr + 7] = yaw_quat(pose[2])
        mujoco.mj_forward(rec.model, data)
        return rec.frame(data, t).astype(int)


@pytest.mark.parametrize("camera", ["top", "follow"])
def test_kinematic_video_frames_show_what_the_physics_would(tmp_path, camera):
    from tracking.controllers import make_controller
    from tracking.experiments.run import run
    from tracking.output.filming import open_video
    from tracking.plants import make_simulator

    sc = load_scenario("lissajous", {"time.duration": 20.0})
    options = VideoOptions(width=320, height=240, fps=5, speed=2, trail=False, camera=camera)
    sim = make_simulator("kinematic", sc, noise=True)
    recorder, observers = open_video(tmp_path / "k.mp4", sc, sim, options)
    with recorder:
        result = run(sc, sim, make_controller("baseline"), seed=0, observers=observers)
        recorder.finish()
    frames = iio.imread(tmp_path / "k.mp4").astype(int)
    assert len(frames) == 51
    # the last frame is the final pose at t = 20 s: compare with the same pose rendered
    # through mj_forward (lights and the tracking camera placed)
    expected = _rendered_at(sc, options, result.states[-1], 20.0)
    assert frames[-1].mean() > 100  # lit (a frame without lights averages about 11)
    assert np.abs(frames[-1] - expected).mean() < 4, "the replay differs from the physics"
    repeats = sum(np.array_equal(a, b) for a, b in zip(frames[:-1], frames[1:], strict=True))
    assert repeats == 0


def test_follow_camera_keeps_the_text_cue_inside_the_frame():
    class NoText(VideoRecorder):
        @staticmethod
        def label_text(t, error, heading):
            return ""

    sc = load_scenario("lissajous")
    options = VideoOptions(camera="follow", trail=False)  # 640 x 480
    frames = {}
    for cls in (VideoRecorder, NoText):
        with cls(REPO / "unused.mp4", sc, options) as rec:
            data = mujoco.MjData(rec.model)
            mujoco.mj_forward(rec.model, data)
            frames[cls] = rec.frame(data, 120.0).astype(int)
    text = np.abs(frames[VideoRecorder] - frames[NoText]).sum(axis=-1) > 30
    rows, cols = np.nonzero(text)
    assert text.sum() > 500, "no text drawn"
    full = len(VideoRecorder.label_text(120.0, 0.5, 0.05))
    assert cols.min() > 2 and cols.max() < options.width - 3 and rows.min() > 2
    assert cols.max() - cols.min() > 4 * full  # the whole line, several pixels per letter


def _distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Each point's distance to the polyline through ``line`` (brute force, every
    segment)."""
    a, b = line[:-1][None], line[1:][None]
    ab = b - a
    s = np.clip(np.sum((points[:, None] - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1),
                                                                   1e-300), 0.0, 1.0)
    return np.linalg.norm(points[:, None] - (a + s[..., None] * ab), axis=-1).min(axis=1)


def test_polylines_are_drawn_through_few_points_within_the_tolerance():
    from tracking.output.polyline import _LINE_TOL, _TRAIL_STEP, Trail, simplify

    sc = load_scenario("lissajous")
    t = np.linspace(0.0, 120.0, 3601)
    ref = np.column_stack([sc.reference.at(t)[:, :2], np.zeros(len(t))])
    line = simplify(ref, _LINE_TOL)
    assert np.array_equal(line[0], ref[0]) and np.array_equal(line[-1], ref[-1])
    assert _distance_to_polyline(ref, line).max() <= _LINE_TOL + 1e-12
    assert len(line) < len(ref) / 5
    # a trail off the reference, as a robot leaves it (a smooth wander of a few cm with a
    # jump every control step): every sample within the tolerance of the drawn line
    rng = np.random.default_rng(0)
    jumps = np.repeat(rng.normal(0.0, 0.01, (len(t) // 15 + 1, 2)), 15, axis=0)[:len(t)]
    wander = 0.05 * np.column_stack([np.sin(0.7 * t), np.cos(1.3 * t)])
    poses = sc.reference.at(t) + np.column_stack([wander + np.cumsum(jumps, 0) * 0.1,
                                                  np.zeros(len(t))])
    trail = Trail()
    for q in poses:
        trail.add(q)
    drawn = trail.points(poses[-1])
    kept = [poses[0, :2]]
    for q in poses[1:]:
        if np.hypot(*(q[:2] - kept[-1])) > _TRAIL_STEP:
            kept.append(q[:2])
    d = _distance_to_polyline(np.array(kept), drawn[:, :2])
    assert d.max() <= _LINE_TOL + 1e-12
    assert np.array_equal(drawn[-1, :2], poses[-1, :2]) and len(drawn) < len(kept) / 2


def test_a_periodic_reference_is_drawn_over_one_lap(tmp_path):
    sc = load_scenario("lissajous")  # 120 s of a 50 s period
    rec = VideoRecorder(tmp_path / "v.mp4", sc, VideoOptions())
    try:
        lap = sc.reference.at(np.linspace(0.0, sc.reference.period_s, 801))[:, :2]
        drawn = rec._ref_path[:, :2]
        assert _distance_to_polyline(lap, np.vstack([drawn, drawn[:1]])).max() < 4e-3
        assert len(drawn) < 400
    finally:
        rec.close()
