"""How a video's frames are drawn fast: the untextured floor, the floor lines stroked into
the frame, and the recorder in a second process. Each is checked against what it
replaces, on real EGL/OSMesa frames."""

import copy
import os
import signal
import time

import numpy as np
import pytest

from tracking.interfaces.cli import main
from tracking.output import background
from tracking.output.background import BackgroundVideo
from tracking.output.overlay import FloorLines, Line
from tracking.output.render import VideoOptions, VideoRecorder, pose_world
from tracking.plants._mujoco import mujoco
from tracking.plants.world import build_model
from tracking.problem.scenario import load_scenario

W, H = 320, 240
BLUE = np.array([0.15, 0.35, 0.95, 1.0], dtype=np.float32)


def _world(name="lissajous"):
    scenario = load_scenario(name)
    model = build_model(scenario)
    data = mujoco.MjData(model)
    pose_world(model, data)
    return scenario, model, data


def _textured_frame(model, data, camera, draw=None):
    """The frame as OpenGL draws it with the world's own floor, ``draw(scene)`` adding
    geoms (a plain mujoco.Renderer, the recorder's render settings)."""
    model = copy.copy(model)
    model.vis.quality.offsamples = 0  # as the recorder's default video.msaa
    renderer = mujoco.Renderer(model, H, W)
    try:
        flags = renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        renderer.update_scene(data, camera=camera)
        if draw is not None:
            draw(renderer.scene)
        return renderer.render()
    finally:
        renderer.close()


def test_the_top_view_floor_looks_as_the_textured_floor(tmp_path):
    scenario, model, data = _world()
    want = _textured_frame(model, data, "top")
    with VideoRecorder(tmp_path / "v.mp4", scenario, VideoOptions(width=W, height=H),
                       model=model) as rec:
        rec.begin(data)
        got, _ = rec.renderer.render_with_depth()
        shown = rec.renderer.model
    floor = model.geom("floor").id
    assert model.mat_texid[model.geom_matid[floor]].max() >= 0  # the physics' world: as it was
    assert shown.mat_texid[shown.geom_matid[floor]].max() < 0  # the video's: untextured
    diff = np.abs(got.astype(int) - want.astype(int)).max(axis=2)
    assert (diff > 8).mean() < 0.02  # the texture's thin edge marks are left out (0.9 %)
    assert got.astype(float).std() > 10  # the checker is there: not a flat floor


@pytest.mark.parametrize("camera", ["overview", "follow"])
def test_other_views_keep_the_textured_floor(tmp_path, camera):
    scenario, model, data = _world()
    want = _textured_frame(model, data, camera)
    with VideoRecorder(tmp_path / "v.mp4", scenario,
                       VideoOptions(width=W, height=H, camera=camera), model=model) as rec:
        rec.begin(data)
        got, _ = rec.renderer.render_with_depth()
    assert np.array_equal(got, want)


def _gl_lines(scene, points, rgba, width):
    """The lines as MuJoCo line geoms, one per segment (what the overlay replaces)."""
    zero3, eye = np.zeros(3), np.eye(3).ravel()
    for a, b in zip(points[:-1], points[1:], strict=True):
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, zero3, zero3, eye, rgba)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, width, a, b)
        scene.ngeom += 1


def _is_blue(frame):
    return np.abs(frame.astype(int) - np.round(BLUE[:3] * 255)).max(axis=2) <= 30


@pytest.mark.parametrize("camera", ["top", "overview"])
@pytest.mark.parametrize("width", [2, 3])
def test_stroked_lines_cover_the_pixels_opengl_lines_do(tmp_path, camera, width):
    scenario, model, data = _world()
    s = np.linspace(0.0, 2.0 * np.pi, 120)
    points = np.column_stack([1.8 * np.cos(s), 1.2 * np.sin(2 * s), np.full(len(s), 0.004)])
    want = _is_blue(_textured_frame(model, data, camera,
                                    lambda scene: _gl_lines(scene, points, BLUE, width)))
    with VideoRecorder(tmp_path / "v.mp4", scenario,
                       VideoOptions(width=W, height=H, camera=camera), model=model) as rec:
        rec.begin(data)
        rec.stroke(points, BLUE, width)
        rgb, depth = rec.renderer.render_with_depth()
        rec._lines.draw(rgb, depth, data, rec._camera.fixedcamid, rec._strokes)
    got = _is_blue(rgb)
    assert want.sum() > 300
    overlap = (got & want).sum() / (got | want).sum()
    assert overlap > 0.75, overlap  # measured 0.81-0.93: a pixel at an edge here or there
    assert 0.9 < got.sum() / want.sum() < 1.15  # as thick


def test_a_line_passing_behind_the_camera_keeps_its_part_in_front(tmp_path):
    """Long straight segments across the arena, seen by the follow camera: each has an end
    behind the camera, and its part in front is drawn as OpenGL clips it."""
    scenario, model, data = _world()
    cam = model.camera("follow").id
    ahead = -data.cam_xmat[cam].reshape(3, 3)[:, 2]
    ahead = ahead[:2] / np.hypot(*ahead[:2])
    side = np.array([-ahead[1], ahead[0]])
    foot = data.cam_xpos[cam][:2]
    # from 3 m ahead of the camera's foot to 2 m behind it, and back, 0.3 m to each side
    points = np.array([[*(foot + 3.0 * ahead + 0.3 * side), 0.004],
                       [*(foot - 2.0 * ahead + 0.3 * side), 0.004],
                       [*(foot - 2.0 * ahead - 0.3 * side), 0.004],
                       [*(foot + 3.0 * ahead - 0.3 * side), 0.004]])
    want = _is_blue(_textured_frame(model, data, "follow",
                                    lambda scene: _gl_lines(scene, points, BLUE, 3)))
    with VideoRecorder(tmp_path / "v.mp4", scenario,
                       VideoOptions(width=W, height=H, camera="follow"), model=model) as rec:
        rec.begin(data)
        rec.stroke(points, BLUE, 3)
        rgb, depth = rec.renderer.render_with_depth()
        _, behind = rec._lines.project(data, rec._camera.fixedcamid, points)
        rec._lines.draw(rgb, depth, data, rec._camera.fixedcamid, rec._strokes)
    got = _is_blue(rgb)
    assert (behind < 0).any() and (behind > 0).any()  # the case under test
    assert want.sum() > 200
    assert (got & want).sum() / (got | want).sum() > 0.75


def test_what_stands_over_a_line_hides_it(tmp_path):
    scenario, model, data = _world()
    (ox, oy, r), *_ = scenario.arena.obstacles
    # a line across the first obstacle, through its centre, and on past it
    points = np.array([[ox - 3 * r, oy, 0.004], [ox + 3 * r, oy, 0.004]])
    frames = {}
    for across in (False, True):
        with VideoRecorder(tmp_path / "v.mp4", scenario,
                           VideoOptions(width=W, height=H, camera="top"), model=model) as rec:
            rec.begin(data)
            if across:
                rec.stroke(points, BLUE, 3)
            rgb, depth = rec.renderer.render_with_depth()
            rec._lines.draw(rgb, depth, data, rec._camera.fixedcamid, rec._strokes)
            frames[across] = rgb
            uv, _ = rec._lines.project(data, rec._camera.fixedcamid,
                                       np.array([[ox, oy, 0.3], [ox + r, oy, 0.3]]))
    blue = _is_blue(frames[True]) & ~_is_blue(frames[False])
    centre, edge = uv
    radius = np.hypot(*(edge - centre))
    rows, cols = np.nonzero(blue)
    inside = np.hypot(cols + 0.5 - centre[0], rows + 0.5 - centre[1]) < radius - 2
    assert blue.sum() > 2 * radius  # drawn on both sides
    assert not inside.any()  # and hidden by the obstacle between them


@pytest.mark.parametrize("camera", ["top", "follow"])
def test_kept_pixels_of_a_growing_line_equal_a_fresh_stroke(camera):
    scenario, model, data = _world()
    lines = FloorLines(model, W, H)
    cam = model.camera(camera).id
    rng = np.random.default_rng(0)
    path = np.column_stack([np.cumsum(rng.normal(0, 0.05, (200, 2)), axis=0),
                            np.full(200, 0.004)])
    depth = np.full((H, W), 1e-6, dtype=np.float32)  # far everywhere: every pixel shows
    for n in (2, 3, 40, 41, 120, 200):
        kept, fresh = np.zeros((H, W, 3), np.uint8), np.zeros((H, W, 3), np.uint8)
        lines.draw(kept, depth, data, cam, [Line(path[:n], BLUE, 3, "trail", n - 2)])
        lines.draw(fresh, depth, data, cam, [Line(path[:n], BLUE, 3)])
        assert np.array_equal(kept, fresh), n
        assert kept.any()


def _run(tmp_path, name, sim, background, *extra):
    out = tmp_path / f"{name}.mp4"
    code = main(["run", "--sim", sim, "--controller", "baseline", "--video", str(out),
                 "--set", f"video.width={W}", "--set", f"video.height={H}",
                 "--set", "time.duration=12", "--set", f"video.background={background}",
                 "--quiet", *extra])
    assert code == 0
    return out.read_bytes()


@pytest.mark.parametrize("sim, renderers", [("mujoco", 2), ("kinematic", 1),
                                           ("kinematic", 3)])
def test_a_video_drawn_in_second_processes_is_the_same_file(tmp_path, sim, renderers):
    """Drawn by one process or shared out among several (each every n-th frame, the
    first encoding them all), the file is the one drawn in the loop, byte for byte."""
    behind = _run(tmp_path, "bg", sim, "true", "--set", f"video.renderers={renderers}")
    inline = _run(tmp_path, "fg", sim, "false")
    assert len(behind) > 10_000
    assert behind == inline
    assert not list(tmp_path.glob(".*"))  # no temporary file left


def _background(tmp_path, renderers=2):
    scenario, model, _ = _world()
    options = VideoOptions(width=W, height=H, renderers=renderers)
    return BackgroundVideo(VideoRecorder, tmp_path / "v.mp4", scenario, options, model,
                           model=model, options=options, renderers=renderers), model


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_a_failure_in_the_second_process_is_raised_here_and_leaves_no_file(tmp_path):
    video, model = _background(tmp_path)
    pids = [proc.pid for proc in video._procs]
    with video:
        video.frame_qpos(model.qpos0, 0.0)
        video.frame_qpos(np.zeros(model.nq + 5), 0.1)  # a world this is not
        with pytest.raises(RuntimeError, match="video: ValueError"):
            for k in range(100):
                video.frame_qpos(model.qpos0, 0.2 + 0.1 * k)
            video.finish()
    assert len(pids) == 2 and all(_gone(pid) for pid in pids)
    assert not list(tmp_path.iterdir())


def test_a_renderer_killed_midway_is_an_error_here_and_leaves_no_file(tmp_path):
    """The second renderer killed: the encoder waiting for its frame says so, that is
    raised here, and no file is left."""
    video, model = _background(tmp_path)
    pids = [proc.pid for proc in video._procs]
    with video:
        for k in range(10):
            video.frame_qpos(model.qpos0, 0.1 * k)
        deadline = time.monotonic() + 60.0
        while video._rendered.value < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(pids[1], signal.SIGKILL)
        with pytest.raises(RuntimeError, match="renderer"):
            for k in range(10, 300):
                video.frame_qpos(model.qpos0, 0.1 * k)
            video.finish()
    assert all(_gone(pid) for pid in pids)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("patience", [10.0, 0.0])
def test_closing_an_unfinished_background_video_stops_it_and_removes_the_file(
        tmp_path, monkeypatch, patience):
    """Asked to stop, the process removes its file; one that does not stop in time
    (patience 0: killed at once) has its file removed by this process."""
    monkeypatch.setattr(background, "_CLOSE_TIMEOUT", patience)
    video, model = _background(tmp_path)
    pids = [proc.pid for proc in video._procs]
    for k in range(60):
        video.frame_qpos(model.qpos0, 0.1 * k)
    deadline = time.monotonic() + 60.0
    while video._rendered.value < 2 and time.monotonic() < deadline:
        time.sleep(0.01)  # its file is open
    assert video._tmp.value and list(tmp_path.glob(".*"))
    video.close()
    assert all(_gone(pid) for pid in pids)
    assert not list(tmp_path.iterdir())
    video.close()  # closing twice is harmless
    with pytest.raises(RuntimeError, match="closed"):
        video.frame_qpos(model.qpos0, 9.0)
