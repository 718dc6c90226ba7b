"""Offscreen videos of runs: the scenario's MuJoCo world rendered with ``mujoco.Renderer``
(EGL by default, or OSMesa; see :mod:`tracking.plants._mujoco`) and written as H.264 MP4.

Each frame shows the robot, the walls and obstacles, the reference path (blue), the
robot's trail (orange), the controller's predicted path when it has one (green), the
current reference point (a sphere coloured from green to red with the position error), and
a text cue with the time and the error. Frames are taken every ``speed / fps`` seconds of
simulated time, so a video lasts ``duration / speed`` seconds.

* ``--sim mujoco``: frames come from the physics itself, taken inside the simulator's
  physics loop (:meth:`MujocoSimulator.add_frame_hook`): the real motion between control
  steps, noise jumps included.
* any other simulator: the recorded poses are replayed into the same world, interpolated
  between control steps, so every run can be filmed.

:mod:`tracking.output.filming` wires a recorder to a simulator both ways
(:func:`~tracking.output.filming.open_video`).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tracking.core.errors import OptionError
from tracking.core.files import publish, temp_beside
from tracking.output.encoder import ThreadedWriter
from tracking.output.floor import PlainFloor
from tracking.output.overlay import DepthRenderer, FloorLines, Line
from tracking.output.polyline import _LINE_TOL, _LINE_Z, Trail, simplify
from tracking.plants._mujoco import GLError, gl_help, mujoco
from tracking.plants.world import BASE_JOINT, TOP_CAMERA, build_model, yaw_quat
from tracking.problem.dynamics import wrap_angle
from tracking.problem.scenario import Scenario

CAMERAS = ("top", "overview", "follow")


@dataclass(frozen=True)
class VideoOptions:
    """``--set video.KEY=VALUE`` options."""

    camera: Literal["top", "overview", "follow"] = "top"
    width: int = 640  # [pixels], even
    height: int = 480  # [pixels], even
    fps: float = 30.0  # frames per second of video
    speed: float = 4.0  # seconds of simulated time per second of video
    trail: bool = True  # draw the robot's trail and the reference path
    shadows: bool = False  # shadows and reflections: prettier, ~4x slower on a CPU
    quality: int = 7  # H.264 quality, 0 (worst) to 10 (best)
    msaa: int = 0  # multisample anti-aliasing samples (0, 2, 4, 8): smoother, ~2x slower at 4
    # render and encode in a second process, beside the run (the same frames): the run
    # then pays only for sending each frame's poses
    background: bool = True
    # processes drawing a background video's frames, each every n-th frame (the first
    # encodes them all): the same file. On 2 cores a second one gained nothing measurable
    # (the frames, the run and the encoder already keep both busy); for more cores.
    renderers: int = 1

    def __post_init__(self):
        if self.camera not in CAMERAS:
            raise OptionError("camera", f"must be one of {', '.join(CAMERAS)}, got {self.camera!r}")
        for key in ("width", "height"):
            v = getattr(self, key)
            if not 16 <= v <= 4096 or v % 2:
                raise OptionError(key, f"must be an even number of pixels in [16, 4096], got {v}")
        if not 1.0 <= self.fps <= 240.0:
            raise OptionError("fps", f"must be in [1, 240], got {self.fps}")
        if not self.speed > 0.0:
            raise OptionError("speed", f"must be > 0, got {self.speed}")
        if self.msaa not in (0, 2, 4, 8):
            raise OptionError("msaa", f"must be 0, 2, 4 or 8, got {self.msaa}")
        if not 0 <= self.quality <= 10:
            raise OptionError("quality", f"must be in 0..10, got {self.quality}")
        if not 1 <= self.renderers <= 8:
            raise OptionError("renderers", f"must be in 1..8, got {self.renderers}")

    @property
    def frame_period(self) -> float:
        """Simulated seconds between two frames."""
        return self.speed / self.fps

    def frame_count(self, duration: float) -> int:
        """Frames of a video of ``duration`` simulated seconds (t = 0 included)."""
        return int(math.floor(duration / self.frame_period + 1e-9)) + 1


_BLUE = np.array([0.15, 0.35, 0.95, 1.0], dtype=np.float32)
_ORANGE = np.array([1.0, 0.5, 0.0, 1.0], dtype=np.float32)
_GREEN = np.array([0.1, 0.75, 0.25, 1.0], dtype=np.float32)
_WHITE = np.array([1.0, 1.0, 1.0, 1.0], dtype=np.float32)
_REF_SAMPLES = 8000  # samples of the reference path, at most, before it is simplified


def _font_scale(width: int) -> mujoco.mjtFontScale:
    """Text sized to the frame, so the text cue fits across it."""
    if width <= 400:
        return mujoco.mjtFontScale.mjFONTSCALE_50
    if width <= 960:
        return mujoco.mjtFontScale.mjFONTSCALE_100
    return mujoco.mjtFontScale.mjFONTSCALE_150


def _error_colour(error: float) -> np.ndarray:
    """Green at 0 m, yellow at 0.25 m, red from 0.5 m of position error (opaque: the
    lines drawn after the scene show through transparent geoms)."""
    s = min(max(error / 0.5, 0.0), 1.0)
    return np.array([min(1.0, 2 * s), min(1.0, 2 * (1 - s)), 0.1, 1.0], dtype=np.float32)


class VideoRecorder:
    """Renders frames of ``model`` (the scenario's world) into an MP4 at ``path``.

    Use as a context manager (or call :meth:`close`): the renderer and the encoder are
    always released. The file appears at ``path`` only on :meth:`finish`; until then it is
    written to a temporary file beside it, which :meth:`close` removes."""

    def __init__(self, path: str | Path, scenario: Scenario, options: VideoOptions | None = None,
                 model: mujoco.MjModel | None = None):
        self.path = Path(path)
        self.scenario = scenario
        self.options = options or VideoOptions()
        self.model = model if model is not None else build_model(scenario)
        self.frames = 0
        # False: frames are drawn and returned, not encoded (a renderer whose frames
        # another recorder's encoder takes, :meth:`append`)
        self.encode = True
        self.renderer: Any = None
        self._writer: Any = None
        self._tmp: Path | None = None
        self._trail = Trail()
        self._plan: np.ndarray | None = None
        self._data: mujoco.MjData | None = None  # for frame_qpos
        # one lap of a periodic reference (the laps overlap), finely sampled, simplified
        span = scenario.steps * scenario.dt
        period = scenario.reference.period_s
        span = min(span, period) if period else span
        ref = scenario.reference.at(np.linspace(
            0.0, span, min(int(16 * span / scenario.dt) + 1, _REF_SAMPLES)))
        self._ref_path = simplify(np.column_stack([ref[:, :2], np.full(len(ref), _LINE_Z)]),
                                  _LINE_TOL)
        opt = self.options
        # the renderer's own copy of the world (the simulator's stays as it is)
        self._floor = PlainFloor(self.model, opt.camera == TOP_CAMERA)
        shown = self._floor.model
        if shown is self.model:
            shown = copy.copy(self.model)
        vis = shown.vis.global_
        vis.offwidth = max(int(vis.offwidth), opt.width)
        vis.offheight = max(int(vis.offheight), opt.height)
        shown.vis.quality.offsamples = opt.msaa
        try:
            self.renderer = DepthRenderer(shown, height=opt.height, width=opt.width,
                                            font_scale=_font_scale(opt.width))
        except Exception as exc:  # EGL/OSMesa failures surface as many exception types
            raise GLError(gl_help(f"{type(exc).__name__}: {exc}")) from None
        flags = self.renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = opt.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = opt.shadows
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = self.model.camera(opt.camera).id
        self._lines = FloorLines(shown, opt.width, opt.height)
        self._strokes: list[Line] = []  # this frame's lines
        self._shown: mujoco.MjData | None = None  # this frame's data

    # ------------------------------------------------------------------ frames

    def open(self) -> None:
        """Start the encoder (called by the first frame)."""
        import imageio.v2 as imageio

        self._tmp = temp_beside(self.path, ".mp4")
        self._writer = ThreadedWriter(imageio.get_writer(
            str(self._tmp), format="FFMPEG", mode="I", fps=self.options.fps, codec="libx264",
            quality=self.options.quality, pixelformat="yuv420p", macro_block_size=2,
            ffmpeg_log_level="error",
            # x264's veryfast preset: 0.63x the encoder's time of its default at about the
            # same size (403 against 386 kB for 450 frames of a run), measured
            output_params=["-preset", "veryfast"],
        ))

    def frame(self, data: mujoco.MjData, t: float) -> np.ndarray:
        """Render ``data`` (its kinematics up to date) as the frame at time ``t`` [s],
        append it to the video and return it."""
        pose = self._pose(data)
        self._trail.add(pose)
        ref = self.scenario.reference.at(np.array([t]))[0]
        error = float(np.hypot(pose[0] - ref[0], pose[1] - ref[1]))
        heading = float(abs(wrap_angle(pose[2] - ref[2])))

        scene = self.begin(data)
        if self.options.trail:
            self.stroke(self._ref_path, _BLUE, 2.0, "reference", len(self._ref_path))
            self.stroke(self._trail.points(pose), _ORANGE, 3.0, "trail", self._trail.settled)
        if self._plan is not None and len(self._plan) > 1:
            plan = np.column_stack([self._plan[:, :2], np.full(len(self._plan), _LINE_Z)])
            self.stroke(plan, _GREEN, 2.0)
        self.add_geom(scene, mujoco.mjtGeom.mjGEOM_SPHERE, [0.07, 0.07, 0.07],
                      [ref[0], ref[1], 0.05], _error_colour(error))
        # A heading arrow over the robot: the chassis is small in a top view of the arena.
        self.arrow(scene, pose, _ORANGE)
        self.label(scene, self._label_position(data, pose), self.label_text(t, error, heading),
                   _WHITE)
        return self.emit()

    def frame_qpos(self, qpos: np.ndarray, t: float) -> np.ndarray:
        """:meth:`frame` of the world posed at ``qpos`` (the simulator's, or a replay's)."""
        return self.frame(self._posed(qpos, t), t)

    def skip_qpos(self, qpos: np.ndarray, t: float) -> None:
        """What :meth:`frame_qpos` keeps of a frame, without drawing it: the robot's trail
        grows as it would (a frame another renderer draws, see :meth:`append`)."""
        self._trail.add(self._pose(self._posed(qpos, t)))

    def append(self, pixels: np.ndarray) -> None:
        """Append a frame drawn elsewhere (another recorder of the same world and options,
        its trail kept by :meth:`skip_qpos` here) to the video."""
        if self._writer is None:
            self.open()
        self._writer.append_data(pixels)
        self.frames += 1

    def _posed(self, qpos: np.ndarray, t: float) -> mujoco.MjData:
        if self._data is None:
            self._data = mujoco.MjData(self.model)
        self._data.qpos[:] = qpos
        self._data.time = t
        pose_world(self.model, self._data)
        return self._data

    def begin(self, data: mujoco.MjData) -> mujoco.MjvScene:
        """Start a frame: the scene of ``data`` seen by the camera, to draw on (the encoder
        is started by the first frame)."""
        if self._writer is None and self.encode:
            self.open()
        self.renderer.update_scene(data, camera=self._camera)
        self._floor.draw(self.renderer.scene)
        self._shown, self._strokes = data, []
        return self.renderer.scene

    def emit(self) -> np.ndarray:
        """Render the scene :meth:`begin` started with the lines :meth:`stroke` asked for,
        append it to the video and return it."""
        pixels, depth = self.renderer.render_with_depth()
        self._lines.draw(pixels, depth, self._shown, self._camera.fixedcamid, self._strokes)
        if self.encode:
            self._writer.append_data(pixels)
        self.frames += 1
        return pixels

    @staticmethod
    def label_text(t: float, error: float, heading: float) -> str:
        """The text cue of a frame."""
        return f"t {t:.1f} s  |p-r| {error:.2f} m  |th-a| {heading:.2f} rad"

    def _label_position(self, data: mujoco.MjData, pose: np.ndarray) -> list[float]:
        """Top-left inside the arena for the fixed cameras; for `follow`, which moves
        with the robot, a point 1 m in front of the camera that projects near the frame's
        top-left corner, so the text (drawn rightwards from it) stays in the frame."""
        if self.options.camera == "follow":
            return self.screen_point(data, -0.95, 0.8)
        xmin, xmax, ymin, ymax = self.scenario.arena.bounds
        return [xmin + 0.05 * (xmax - xmin), ymax - 0.05 * (ymax - ymin), 0.3]

    def screen_point(self, data: mujoco.MjData, x: float, y: float) -> list[float]:
        """The point 1 m in front of the camera that projects at (``x``, ``y``) of the
        frame, both from -1 (left, bottom) to 1 (right, top): a place for text that stays
        in the frame whatever the camera does."""
        cam = self._camera.fixedcamid
        pos, rot = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
        half_h = math.tan(math.radians(self.model.cam_fovy[cam]) / 2.0)
        half_w = half_h * self.options.width / self.options.height
        # camera frame: x right, y up, looking along -z
        point = pos - rot[:, 2] + rot[:, 0] * (x * half_w) + rot[:, 1] * (y * half_h)
        return [float(v) for v in point]

    def set_plan(self, plan: np.ndarray | None) -> None:
        """The controller's predicted positions (N, 2) to draw, or None."""
        self._plan = None if plan is None else np.asarray(plan, dtype=float)

    def _pose(self, data: mujoco.MjData) -> np.ndarray:
        from tracking.plants.mujoco_plant import chassis_pose

        return chassis_pose(data, int(self.model.jnt_qposadr[self.model.joint(BASE_JOINT).id]))

    @staticmethod
    def add_geom(scene: mujoco.MjvScene, kind, size, pos, rgba) -> mujoco.MjvGeom | None:
        """A decoration geom added to ``scene``, or None when the scene is full."""
        if scene.ngeom >= scene.maxgeom:
            return None
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, kind, np.asarray(size, float), np.asarray(pos, float),
                            np.eye(3).ravel(), rgba)
        geom.category = mujoco.mjtCatBit.mjCAT_DECOR
        scene.ngeom += 1
        return geom

    @classmethod
    def arrow(cls, scene: mujoco.MjvScene, pose: np.ndarray, rgba: np.ndarray) -> None:
        """A heading arrow 0.25 m long over the robot at ``pose`` (x, y, θ)."""
        arrow = cls.add_geom(scene, mujoco.mjtGeom.mjGEOM_ARROW, [0.0, 0.0, 0.0], [0, 0, 0],
                             rgba)
        if arrow is not None:
            tip = pose[:2] + 0.25 * np.array([math.cos(pose[2]), math.sin(pose[2])])
            mujoco.mjv_connector(arrow, mujoco.mjtGeom.mjGEOM_ARROW, 0.015,
                                 np.array([pose[0], pose[1], 0.12]), np.array([*tip, 0.12]))

    @classmethod
    def label(cls, scene: mujoco.MjvScene, pos, text: str, rgba: np.ndarray) -> None:
        """Text drawn rightwards from the point ``pos``, in the colour ``rgba``."""
        geom = cls.add_geom(scene, mujoco.mjtGeom.mjGEOM_LABEL, [0.1, 0.1, 0.1], pos, rgba)
        if geom is not None:
            geom.label = text

    def stroke(self, points: np.ndarray, rgba: np.ndarray, width_px: float,
               key: str | None = None, stable: int = 0) -> None:
        """A polyline through ``points`` (N, 3) on the floor, ``width_px`` wide, drawn
        into this frame (:mod:`tracking.output.overlay`); ``key`` names a line whose first
        ``stable`` points are the same in every frame."""
        self._strokes.append(Line(points, rgba, width_px, key, stable))

    # ------------------------------------------------------------------ lifetime

    @property
    def unfinished(self) -> Path | None:
        """The temporary file the video is written to until :meth:`finish`, if any."""
        return self._tmp

    def finish(self) -> Path:
        """Close the encoder and move the video to ``path``."""
        if self._writer is None:
            raise RuntimeError("no frame was rendered")
        self._writer.close()
        self._writer = None
        publish(self._tmp, self.path)
        self._tmp = None
        return self.path

    def close(self) -> None:
        """Release the encoder and the renderer; remove an unfinished video."""
        if self._writer is not None:
            try:
                self._writer.close()
            finally:
                self._writer = None
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def between(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """The pose a fraction ``s`` (clipped to [0, 1]) of the way from pose ``a`` to ``b``:
    a straight line, the heading turning along the shorter arc."""
    s = min(max(s, 0.0), 1.0)
    turn = float(wrap_angle(b[2] - a[2]))
    return np.array([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), a[2] + s * turn])


def pose_at(states: np.ndarray, dt: float, t: float) -> np.ndarray:
    """The pose at time ``t`` [s] of a run's ``states`` (one row per control step of
    ``dt`` s), interpolated between steps as :class:`PoseReplay` does."""
    k = min(max(int(math.floor(t / dt + 1e-9)), 0), len(states) - 2)
    return between(states[k], states[k + 1], (t - k * dt) / dt)


def place(qpos: np.ndarray, adr: int, z: float, pose: np.ndarray) -> None:
    """Put the free joint whose position starts at ``qpos[adr]`` at ``pose`` (x, y, θ),
    at height ``z``, upright."""
    qpos[adr:adr + 3] = (pose[0], pose[1], z)
    qpos[adr + 3:adr + 7] = yaw_quat(pose[2])


def pose_world(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Bring ``data`` up to date with its ``qpos`` for rendering, without physics."""
    # Positions of bodies and geoms, then the centres of mass the tracking camera
    # follows, then cameras and lights: without the last two the frame is lit from
    # nowhere and the follow camera stays where the run started.
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_camlight(model, data)
