"""The video of ``tracking compare``: several runs of one scenario in one video, each
controller in its own colour (:data:`tracking.output.compare.PALETTE`).

The video is made by the one renderer (:class:`tracking.output.render.VideoRecorder`) on
the scenario's world with one robot per controller: the world's own robot and copies of
``models/diffdrive.xml`` attached with a name prefix (``robot1/``, ...), each recoloured.
None of them is simulated: the recorded poses are replayed, interpolated between control
steps as :class:`~tracking.output.filming.PoseReplay` does, so runs of any plant are filmed
alike. Each frame shows the reference path (blue), every robot with its trail, heading
arrow in its colour and its name, the current reference point (a small blue sphere), and
a legend with the time and each controller's colour and position error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from tracking.output.compare import colours
from tracking.output.polyline import Trail
from tracking.output.render import (
    _BLUE,
    _WHITE,
    VideoOptions,
    VideoRecorder,
    _font_scale,
    place,
    pose_at,
    pose_world,
)
from tracking.plants._mujoco import mujoco
from tracking.plants.world import BASE_JOINT, MODELS_DIR, build_spec
from tracking.problem.scenario import Scenario

if TYPE_CHECKING:
    from tracking.experiments.run import RunResult

ROBOT_XML = MODELS_DIR / "diffdrive.xml"

_REF_POINT = np.array([0.15, 0.35, 0.95, 1.0], dtype=np.float32)  # the reference's blue
_PAINTED = ("shell", "deck")  # the robot's materials that take its colour
_MARKER_RGBA = [1.0, 1.0, 1.0, 1.0]
# The arena's lights brighten a matt surface facing up by about 1/0.7: colours painted
# this much darker show as themselves in a top view.
_LIT = 0.7  # the heading marker on the deck, white on every robot
# Text line height in pixels, by the renderer's font scale (see render._font_scale).
_LINE_PX = {mujoco.mjtFontScale.mjFONTSCALE_50: 12, mujoco.mjtFontScale.mjFONTSCALE_100: 22,
            mujoco.mjtFontScale.mjFONTSCALE_150: 32}


def _paint(spec: mujoco.MjSpec, rgb: Sequence[float], solid: bool) -> None:
    """Paint the robot of ``spec`` (the only owner of its materials) ``rgb``, matt, so that
    it shows that colour under the arena's lights; ``solid=False``: it touches nothing."""
    for m in spec.materials:
        if m.name in _PAINTED:
            m.rgba = [*(_LIT * np.asarray(rgb)), 1.0]
            m.specular, m.shininess, m.reflectance = 0.0, 0.0, 0.0
        elif m.name == "marker":
            m.rgba = _MARKER_RGBA
    if not solid:
        for g in spec.geoms:
            g.contype, g.conaffinity = 0, 0


def compare_model(scenario: Scenario, rgbs: Sequence[Sequence[float]]) -> mujoco.MjModel:
    """The scenario's world with ``len(rgbs)`` robots, robot i painted ``rgbs[i]``: the
    world's own (joint ``base``) and copies whose names start with ``robot<i>/``."""
    spec = build_spec(scenario)
    _paint(spec, rgbs[0], solid=True)
    for i, rgb in enumerate(rgbs[1:], start=1):
        robot = mujoco.MjSpec.from_file(str(ROBOT_XML))
        _paint(robot, rgb, solid=False)
        spec.attach(robot, prefix=f"robot{i}/", frame=spec.worldbody.add_frame())
    return spec.compile()


def robot_joint(i: int) -> str:
    """The free joint of robot ``i`` in :func:`compare_model`."""
    return BASE_JOINT if i == 0 else f"robot{i}/{BASE_JOINT}"


class CompareRecorder(VideoRecorder):
    """A :class:`VideoRecorder` of several robots, one per label, on one world."""

    def __init__(self, path: str | Path, scenario: Scenario, labels: Sequence[str],
                 options: VideoOptions | None = None):
        self.labels = list(labels)
        rgbs = colours(len(labels))
        self.rgbas = [np.array([*c, 1.0], dtype=np.float32) for c in rgbs]
        self._shaded = [np.array([*(_LIT * np.asarray(c)), 1.0], dtype=np.float32) for c in rgbs]
        super().__init__(path, scenario, options, model=compare_model(scenario, rgbs))
        self.data = mujoco.MjData(self.model)
        self._adrs = [int(self.model.jnt_qposadr[self.model.joint(robot_joint(i)).id])
                      for i in range(len(labels))]
        self._z = float(self.model.qpos0[self._adrs[0] + 2])
        self._trails = [Trail() for _ in labels]
        # a legend line's height, from -1 (bottom) to 1 (top) of the frame, and the size
        # of a pixel 1 m in front of the camera, where the legend is drawn
        line_px = _LINE_PX[_font_scale(self.options.width)]
        self._line = 2.0 * line_px / self.options.height
        fovy = math.radians(self.model.cam_fovy[self._camera.fixedcamid])
        self._swatch = 0.3 * line_px * 2.0 * math.tan(fovy / 2.0) / self.options.height

    def frame_poses(self, poses: Sequence[np.ndarray], t: float) -> np.ndarray:
        """Render the robots at ``poses`` (one (x, y, θ) per label) as the frame at time
        ``t`` [s], append it to the video and return it."""
        for adr, pose in zip(self._adrs, poses, strict=True):
            place(self.data.qpos, adr, self._z, pose)
        self.data.time = t
        pose_world(self.model, self.data)
        ref = self.scenario.reference.at(np.array([t]))[0]
        scene = self.begin(self.data)
        if self.options.trail:
            self.stroke(self._ref_path, _BLUE, 2.0, "reference", len(self._ref_path))
        self.add_geom(scene, mujoco.mjtGeom.mjGEOM_SPHERE, [0.035] * 3,
                      [ref[0], ref[1], 0.05], _REF_POINT)
        self._legend(scene, 0, f"t {t:.1f} s", None)
        for i, (pose, rgba) in enumerate(zip(poses, self.rgbas, strict=True)):
            self._trails[i].add(pose)
            if self.options.trail:
                self.stroke(self._trails[i].points(pose), rgba, 3.0, f"trail{i}",
                            self._trails[i].settled)
            self.arrow(scene, pose, self._shaded[i])
            # names stacked by index, apart even where robots meet
            self.label(scene, [pose[0] + 0.1, pose[1] + 0.1 - 0.15 * i, 0.2], self.labels[i],
                       _WHITE)
            error = float(np.hypot(pose[0] - ref[0], pose[1] - ref[1]))
            self._legend(scene, i + 1, f"{self.labels[i]}  |p-r| {error:.2f} m", rgba)
        return self.emit()

    def _legend(self, scene: mujoco.MjvScene, line: int, text: str, rgba) -> None:
        """Line ``line`` of the legend in the frame's top-left corner: ``text`` after a
        dot of colour ``rgba`` (MuJoCo draws every text white)."""
        y = 0.85 - line * self._line
        if rgba is not None:
            self.add_geom(scene, mujoco.mjtGeom.mjGEOM_SPHERE, [self._swatch] * 3,
                          self.screen_point(self.data, -0.93, y + 0.3 * self._line), rgba)
        self.label(scene, self.screen_point(self.data, -0.89, y), text, _WHITE)


def write_video(path: str | Path, labels: Sequence[str], results: Sequence[RunResult],
                options: VideoOptions | None = None, progress: bool = False) -> Path:
    """An MP4 at ``path`` of ``results`` (runs of one scenario), robot i labelled
    ``labels[i]``: a frame every ``options.frame_period`` s of simulated time."""
    scenario = results[0].scenario
    options = options or VideoOptions()
    dt = scenario.dt
    count = options.frame_count(scenario.steps * dt)
    with CompareRecorder(path, scenario, labels, options) as recorder:
        frames = range(count)
        if progress:
            frames = tqdm(frames, desc="video", unit="frame", leave=False)
        for j in frames:
            t = j * options.frame_period
            recorder.frame_poses([pose_at(r.states, dt, t) for r in results], t)
        return recorder.finish()
