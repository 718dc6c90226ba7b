"""``tracking bench mujoco``: the MuJoCo plant's speed without rendering (episode real-time
factor) and the video path's speed (frames per second, rendering and encoding)."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from tracking.controllers import make_controller
from tracking.core.errors import UserError
from tracking.core.files import check_outputs, write_json_atomic
from tracking.experiments.run import run
from tracking.plants import plant_scenario
from tracking.problem.scenario import load_scenario

# MuJoCo and the renderer are imported when this benchmark runs, not when `tracking`
# builds its parser: a GL backend that cannot load fails this command only, in one line.


def register(sub) -> None:
    p = sub.add_parser("mujoco", help="MuJoCo episode real-time factor and render fps",
                       description="Run the baseline on the scenario in MuJoCo without "
                       "rendering (real-time factor, target >= 100x), then render and encode "
                       "frames offscreen (fps, target >= 30 at 640x480).")
    p.add_argument("--scenario", default="lissajous", metavar="NAME|PATH")
    p.add_argument("--episodes", type=int, default=3, help="episodes timed (default: 3)")
    p.add_argument("--frames", type=int, default=150, help="frames rendered (default: 150)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    p.add_argument("--force", action="store_true", help="overwrite --json")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    from tracking.output.render import VideoOptions

    check_outputs({"--json": args.json}, args.force)
    if args.episodes < 1 or args.frames < 2:
        raise UserError("--episodes must be >= 1 and --frames >= 2")
    scenario = plant_scenario("mujoco", load_scenario(args.scenario))
    duration = scenario.steps * scenario.dt
    wall = episode_wall(scenario, args.episodes)
    rtf = duration / wall
    physics_ms = wall / scenario.steps * 1e3
    options = VideoOptions(width=args.width, height=args.height)
    frame_s, fps_overall = render_times(scenario, options, args.frames)
    fps = 1.0 / float(np.median(frame_s))

    figures = {
        "scenario": scenario.name, "episodes": args.episodes, "steps": scenario.steps,
        "episode_wall_s_median": wall, "real_time_factor": rtf,
        "ms_per_control_step": physics_ms,
        "render": {"width": args.width, "height": args.height, "frames": args.frames,
                   "fps": fps, "fps_overall": fps_overall,
                   "frame_ms_median": 1e3 / fps, "camera": options.camera, "msaa": options.msaa},
        "targets": {"real_time_factor": 100.0, "render_fps": 30.0},
    }
    print(f"MuJoCo episode ({scenario.name}, {scenario.steps} steps, {duration:g} s simulated, "
          f"baseline, no rendering): median {wall:.3f} s over {args.episodes} -> "
          f"{rtf:.0f}x real time ({physics_ms:.2f} ms per control step) [target >= 100x]")
    print(f"Offscreen video {args.width}x{args.height} ({options.camera} camera, render + "
          f"H.264 encode): median {1e3 / fps:.1f} ms a frame -> {fps:.1f} frames/s "
          f"({fps_overall:.1f} overall, {args.frames} frames) [target >= 30]")
    if args.json:
        write_json_atomic(args.json, figures)
    return 0


def episode_wall(scenario, episodes: int) -> float:
    """The median wall time of ``episodes`` baseline episodes on MuJoCo, no rendering."""
    from tracking.plants.mujoco_sim import MujocoSimulator

    walls = []
    for seed in range(episodes):
        sim = MujocoSimulator(scenario, noise=True)
        result = run(scenario, sim, make_controller("baseline"), seed=seed)
        walls.append(result.wall_time_s)
        sim.close()
    return float(np.median(walls))


def render_times(scenario, options, frames: int) -> tuple[list[float], float]:
    """Seconds to render and encode each of ``frames`` recorded poses (``options``: the
    :class:`~tracking.output.render.VideoOptions`), and the frames per second over all of
    them (posing included)."""
    from tracking.output.render import VideoRecorder
    from tracking.plants._mujoco import mujoco
    from tracking.plants.mujoco_sim import MujocoSimulator

    sim = MujocoSimulator(scenario, noise=True)
    sim.reset(0)
    with tempfile.TemporaryDirectory() as tmp:
        with VideoRecorder(Path(tmp) / "bench.mp4", scenario, options, model=sim.model) as rec:
            rec.frame(sim.data, 0.0)  # warm up: context, encoder
            poses = []
            for _ in range(frames):
                sim.step(np.array([0.5, 0.3]))
                poses.append(sim.data.qpos.copy())
            frame_s = []
            t0 = time.perf_counter()
            for i, q in enumerate(poses):
                sim.data.qpos[:] = q
                mujoco.mj_kinematics(sim.model, sim.data)
                t1 = time.perf_counter()
                rec.frame(sim.data, (i + 1) * scenario.dt)
                frame_s.append(time.perf_counter() - t1)
            rec.finish()
            fps_overall = frames / (time.perf_counter() - t0)
    sim.close()
    return frame_s, fps_overall
