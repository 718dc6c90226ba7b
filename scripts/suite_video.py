"""Run a controller (CEC by default) on a dm_control suite task and film it with
``env.physics.render``: an MP4 of the physics itself, frames taken between control steps.

    python scripts/suite_video.py --task lissajous --out videos/suite_lissajous_cec.mp4
    python scripts/suite_video.py --task circle_noisy --controller baseline --camera overview

The robot's shell turns green with the task's reward (``visualize_reward``); the reference
path is drawn in blue, the current reference point as a sphere, and a text overlay gives
the time, the step's tracking error and the return so far. Prints the run's metrics.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from tracking.core.errors import UserError
from tracking.core.files import check_outputs
from tracking.experiments.arguments import parse_sets
from tracking.interfaces.cli import ArgumentParser
from tracking.plants._mujoco import mujoco

CAMERAS = ("top", "overview", "follow")
_BLUE = np.array([0.15, 0.35, 0.95, 1.0], dtype=np.float32)
_RED = np.array([0.95, 0.2, 0.1, 0.9], dtype=np.float32)


def _add_geom(scene, kind, size, pos, rgba):
    """Append a decoration geom to ``scene`` (dm_control's MjvScene lists only the first
    ``ngeom`` geoms, so the count goes up first); None when the scene is full."""
    if scene.ngeom >= scene.maxgeom:
        return None
    scene.ngeom += 1
    geom = scene.geoms[scene.ngeom - 1]
    mujoco.mjv_initGeom(geom, kind, np.asarray(size, float), np.asarray(pos, float),
                        np.eye(3).ravel(), rgba)
    geom.category = mujoco.mjtCatBit.mjCAT_DECOR
    return geom


def _polyline(scene, points: np.ndarray, rgba: np.ndarray, width_px: float) -> None:
    for a, b in zip(points[:-1], points[1:], strict=True):
        geom = _add_geom(scene, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), rgba)
        if geom is None:
            return
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, width_px, a, b)


def default_controller() -> str:
    """CEC when it is registered, else the baseline."""
    from tracking.controllers import CONTROLLERS

    return "cec" if "cec" in CONTROLLERS else "baseline"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = ArgumentParser(prog="suite_video.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="lissajous", help="a diffdrive task (default: lissajous)")
    p.add_argument("--controller", default=None,
                   help="controller name (default: cec when available, else baseline)")
    p.add_argument("--seed", type=int, default=0, help="the task's random seed (default: 0)")
    p.add_argument("--time-limit", type=float, default=None,
                   help="episode length [s] (default: the scenario's duration)")
    p.add_argument("--set", action="append", default=[], metavar="NS.KEY=VALUE",
                   help="controller options, e.g. --set cec.horizon=15")
    p.add_argument("--out", default=None, help="MP4 path (default: videos/suite_TASK_CTRL.mp4)")
    p.add_argument("--camera", default="top", choices=CAMERAS)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=float, default=30.0, help="video frames per second")
    p.add_argument("--speed", type=float, default=4.0,
                   help="simulated seconds per second of video (default: 4)")
    p.add_argument("--shadows", action="store_true",
                   help="shadows and reflections: prettier, ~4x slower on a CPU")
    p.add_argument("--force", action="store_true", help="overwrite --out")
    return p.parse_args(argv)


class Filmer:
    """Renders ``env.physics`` every ``period`` simulated seconds from inside the physics
    loop (``Physics.after_substep``) and appends the frames to an imageio writer."""

    def __init__(self, env, writer, camera: str, width: int, height: int, period: float,
                 shadows: bool = False):
        from dm_control.mujoco.engine import TextOverlay

        self.env, self.writer = env, writer
        self.camera, self.width, self.height, self.period = camera, width, height, period
        self.frames = 0
        self.episode_return = 0.0
        self._flags = {"shadow": shadows, "reflection": shadows}
        self._overlay = TextOverlay
        scenario = env.task.scenario
        t = np.linspace(0.0, scenario.steps * scenario.dt, min(2 * scenario.steps + 1, 500))
        ref = scenario.reference.at(t)
        self._path = np.column_stack([ref[:, :2], np.full(len(ref), 0.004)])

    def __call__(self, physics) -> None:
        now = physics.time() + 0.5 * physics.timestep()
        while self.frames * self.period <= now:
            self.frame(physics, self.frames * self.period)

    def frame(self, physics, t: float) -> None:
        task = self.env.task
        ref = task.scenario.reference.at(np.array([t]))[0]

        def decorate(_, scene) -> None:
            _polyline(scene, self._path, _BLUE, 2.0)
            _add_geom(scene, mujoco.mjtGeom.mjGEOM_SPHERE, [0.07, 0.07, 0.07],
                      [ref[0], ref[1], 0.05], _RED)

        error = task.tracking_error(physics)
        text = self._overlay(f"{task.task_name}  t {t:5.1f} s",
                             f"error {error:4.2f}  return {self.episode_return:6.1f}")
        pixels = physics.render(height=self.height, width=self.width, camera_id=self.camera,
                                overlays=(text,), scene_callback=decorate,
                                render_flag_overrides=self._flags)
        self.writer.append_data(pixels)
        self.frames += 1


def main(argv: list[str] | None = None) -> int:
    from tracking.controllers import make_controller
    from tracking.interfaces import suite

    args = parse_args(argv)
    controller_name = args.controller or default_controller()
    out = Path(args.out or f"videos/suite_{args.task}_{controller_name}.mp4")
    check_outputs({"--out": str(out)}, args.force)
    if out.suffix.lower() != ".mp4":
        raise UserError(f"--out {out}: use a .mp4 file name")
    if not (16 <= args.width <= 1920 and 16 <= args.height <= 1080
            and args.width % 2 == 0 and args.height % 2 == 0):
        raise UserError("--width/--height: even numbers of pixels up to 1920x1080")
    if args.fps <= 0 or args.speed <= 0:
        raise UserError("--fps and --speed must be > 0")
    if ("diffdrive", args.task) not in suite.ALL_TASKS:
        raise UserError(f"--task {args.task}: unknown (tasks: "
                        f"{', '.join(t for _, t in suite.ALL_TASKS)})")
    _, option_sets = parse_sets(args.set)
    controller = make_controller(controller_name, option_sets.get(controller_name),
                                 option_sets.get("safety"))
    env = suite.load("diffdrive", args.task, visualize_reward=True,
                     task_kwargs={"random": args.seed, "time_limit": args.time_limit})

    import imageio.v2 as imageio

    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=".mp4")
    os.close(fd)
    writer = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=args.fps, codec="libx264",
                                quality=7, pixelformat="yuv420p", macro_block_size=2,
                                ffmpeg_log_level="error")
    try:
        filmer = Filmer(env, writer, args.camera, args.width, args.height,
                        args.speed / args.fps, args.shadows)
        env.physics.after_substep = filmer

        def add_reward(k, ts, env, controller) -> None:
            filmer.episode_return += ts.reward

        result = suite.rollout(env, controller, observers=(add_reward,))
        writer.close()
        writer = None
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, out)
    finally:
        if writer is not None:
            writer.close()
        Path(tmp).unlink(missing_ok=True)
    print(result.summary())
    print(f"wrote {out} ({filmer.frames} frames, {args.camera} camera, "
          f"{args.width}x{args.height} at {args.fps:g} fps)")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except UserError as exc:
        print(f"suite_video.py: error: {exc}", file=sys.stderr)
        sys.exit(2)
