"""``tracking bench suite``: control steps per second of a dm_control suite environment
driven by uniformly random actions, measured side by side with the bare MuJoCo plant
(``MujocoSimulator.step``) on the same scenario from the same start with the same controls,
so the suite's own overhead (observation, reward, dm_env bookkeeping) shows."""

from __future__ import annotations

import argparse
import time

import numpy as np

from tracking.arguments import seed
from tracking.files import check_outputs, write_json_atomic


def register(sub) -> None:
    p = sub.add_parser("suite", help="dm_control suite: control steps per second",
                       description="Step a tracking.suite environment with uniformly random "
                       "actions for whole episodes and print the median control steps per "
                       "second, next to the bare MuJoCo plant stepping the same controls.")
    p.add_argument("--task", default="lissajous_noisy",
                   help="a task of the diffdrive domain (default: lissajous_noisy)")
    p.add_argument("--episodes", type=int, default=5, help="episodes timed (default: 5)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the actions and the noise")
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    p.add_argument("--force", action="store_true", help="overwrite --json")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    from tracking import suite
    from tracking.errors import UserError
    from tracking.sim.mujoco_sim import MujocoSimulator

    check_outputs({"--json": args.json}, args.force)
    if args.episodes < 1:
        raise UserError("--episodes must be >= 1")
    if ("diffdrive", args.task) not in suite.ALL_TASKS:
        names = ", ".join(t for _, t in suite.ALL_TASKS)
        raise UserError(f"--task {args.task}: unknown task (choose from {names})")
    env = suite.load("diffdrive", args.task, task_kwargs={"random": args.seed})
    task = env.task
    spec = env.action_spec()
    rng = np.random.RandomState(args.seed)
    sim = MujocoSimulator(task.scenario, noise=task.noise)

    suite_sps, plant_sps, steps = [], [], 0
    for episode in range(args.episodes):
        env.reset()
        start = env.physics.pose()  # the plant replays the episode from the same start
        ts = None
        actions = []
        t0 = time.perf_counter()
        while ts is None or not ts.last():
            a = rng.uniform(spec.minimum, spec.maximum)
            actions.append(a)
            ts = env.step(a)
        wall = time.perf_counter() - t0
        steps = len(actions)
        suite_sps.append(steps / wall)

        controls = [task.control_from_action(a) for a in actions]
        sim.reset(args.seed + episode)
        sim.plant.set_pose(start)
        sim.plant.finish()
        t0 = time.perf_counter()
        for u in controls:
            sim.step(u)
        plant_sps.append(steps / (time.perf_counter() - t0))
    sim.close()

    sps, plant = float(np.median(suite_sps)), float(np.median(plant_sps))
    dt = task.scenario.dt
    figures = {
        "task": args.task, "episodes": args.episodes, "steps_per_episode": steps,
        "control_timestep_s": dt, "physics_steps_per_control_step":
            int(round(dt / env.physics.timestep())),
        "suite_steps_per_s": sps, "suite_steps_per_s_all": suite_sps,
        "plant_steps_per_s": plant, "plant_steps_per_s_all": plant_sps,
        "suite_ms_per_step": 1e3 / sps, "overhead_ms_per_step": 1e3 / sps - 1e3 / plant,
        "real_time_factor": sps * dt,
    }
    print(f"Suite diffdrive/{args.task}, random actions, {args.episodes} episodes of "
          f"{steps} steps: median {sps:.0f} control steps/s ({1e3 / sps:.2f} ms a step, "
          f"{sps * dt:.0f}x real time)")
    print(f"Bare MuJoCo plant, same controls: median {plant:.0f} steps/s; suite overhead "
          f"{1e3 / sps - 1e3 / plant:.3f} ms a step (observation, reward, dm_env)")
    if args.json:
        write_json_atomic(args.json, figures)
    return 0
