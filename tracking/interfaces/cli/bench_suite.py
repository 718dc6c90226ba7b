"""``tracking bench suite``: control steps per second of a dm_control suite environment
driven by uniformly random actions, measured side by side with the bare MuJoCo plant
(``MujocoSimulator.step``) on the same scenario from the same start with the same controls,
so the suite's own overhead (observation, reward, dm_env bookkeeping) shows."""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np

from tracking.core.errors import UserError
from tracking.core.files import check_outputs, write_json_atomic
from tracking.experiments.arguments import seed


def register(sub) -> None:
    p = sub.add_parser("suite", help="dm_control suite: control steps per second",
                       description="Step a tracking.interfaces.suite environment with uniformly "
                       "random actions for whole episodes and print the median control steps per "
                       "second, next to the bare MuJoCo plant stepping the same controls.")
    p.add_argument("--task", default="lissajous_noisy",
                   help="a task of the diffdrive domain (default: lissajous_noisy)")
    p.add_argument("--episodes", type=int, default=5, help="episodes timed (default: 5)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the actions and the noise")
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    p.add_argument("--force", action="store_true", help="overwrite --json")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    # the suite imports dm_control and MuJoCo: only when this bench runs, not for every
    # command line the CLI parses
    from tracking.interfaces import suite
    from tracking.plants.mujoco_sim import MujocoSimulator

    check_outputs({"--json": args.json}, args.force)
    if args.episodes < 1:
        raise UserError("--episodes must be >= 1")
    if ("diffdrive", args.task) not in suite.ALL_TASKS:
        names = ", ".join(t for _, t in suite.ALL_TASKS)
        raise UserError(f"--task {args.task}: unknown task (choose from {names})")
    env = suite.load("diffdrive", args.task, task_kwargs={"random": args.seed})
    sim = MujocoSimulator(env.task.scenario, noise=env.task.noise)
    try:
        suite_sps, plant_sps, steps = _time_episodes(env, sim, args.episodes, args.seed)
    finally:
        sim.close()
    figures = _figures(args, env, suite_sps, plant_sps, steps)
    sps, plant = figures["suite_steps_per_s"], figures["plant_steps_per_s"]
    dt = figures["control_timestep_s"]
    print(f"Suite diffdrive/{args.task}, random actions, {args.episodes} episodes of "
          f"{steps} steps: median {sps:.0f} control steps/s ({1e3 / sps:.2f} ms a step, "
          f"{sps * dt:.0f}x real time)")
    print(f"Bare MuJoCo plant, same controls and noise, timed step by step alongside: median "
          f"{plant:.0f} steps/s; suite/plant {figures['suite_over_plant']:.3f} (median of the "
          f"episodes); overhead {figures['overhead_ms_per_step']:.3f} ms a step (observation, "
          "reward, dm_env)")
    if args.json:
        write_json_atomic(args.json, figures)
    return 0


def _time_episodes(env, sim, episodes: int, seed: int) -> tuple[list[float], list[float], int]:
    """Control steps per second of the suite and of the bare plant in each episode, and the
    steps of an episode. Side by side, step by step: each control step of the suite, then
    the same control on the bare plant (from the same start, with the same noise), so both
    see the machine's load alike."""
    task, spec = env.task, env.action_spec()
    rng = np.random.RandomState(seed)
    suite_sps, plant_sps, steps = [], [], 0
    clock = time.perf_counter
    for _ in range(episodes):
        env.reset()
        sim.reset()
        sim.plant.set_pose(env.physics.pose())
        sim.plant.finish()
        sim.rng = copy.deepcopy(task.noise_rng)  # the same noise: the same trajectory, bit for bit
        ts, steps, suite_s, plant_s = None, 0, 0.0, 0.0
        while ts is None or not ts.last():
            a = rng.uniform(spec.minimum, spec.maximum)
            u = task.control_from_action(a)
            t0 = clock()
            ts = env.step(a)
            t1 = clock()
            sim.step(u)
            plant_s += clock() - t1
            suite_s += t1 - t0
            steps += 1
        suite_sps.append(steps / suite_s)
        plant_sps.append(steps / plant_s)
    return suite_sps, plant_sps, steps


def _figures(args: argparse.Namespace, env, suite_sps: list[float], plant_sps: list[float],
             steps: int) -> dict:
    sps, plant = float(np.median(suite_sps)), float(np.median(plant_sps))
    ratios = [a / b for a, b in zip(suite_sps, plant_sps, strict=True)]
    dt = env.task.scenario.dt
    return {
        "task": args.task, "episodes": args.episodes, "steps_per_episode": steps,
        "control_timestep_s": dt, "physics_steps_per_control_step":
            int(round(dt / env.physics.timestep())),
        "suite_steps_per_s": sps, "suite_steps_per_s_all": suite_sps,
        "plant_steps_per_s": plant, "plant_steps_per_s_all": plant_sps,
        "suite_ms_per_step": 1e3 / sps, "overhead_ms_per_step": 1e3 / sps - 1e3 / plant,
        "real_time_factor": sps * dt,
        "suite_over_plant": float(np.median(ratios)), "suite_over_plant_all": ratios,
    }
