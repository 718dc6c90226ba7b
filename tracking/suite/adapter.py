"""Drive a suite environment with one of the project's controllers.

:func:`rollout` is the agent loop of dm_env (reset, then step until the last time step)
with a :class:`tracking.controllers.base.Controller` as the agent: at every step it gets the
robot's true pose (``env.physics.pose()``), returns (v, ω), and the adapter turns that into
the task's action (normalised or not). The arrays it records are the ones of
:func:`tracking.run.run`, so the metrics come from :func:`tracking.metrics.compute_metrics`,
the same figures ``tracking run`` prints.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tracking.controllers.base import Controller
from tracking.metrics import compute_metrics
from tracking.run import check_control
from tracking.scenario import Scenario
from tracking.suite.diffdrive import Track

# Called after every step with (k, time step, env, controller).
StepObserver = Callable[[int, Any, Any, Controller], None]


@dataclass
class SuiteRollout:
    """One episode. ``states``, ``refs``: K+1 rows (k = 0..K); ``controls`` (v, ω),
    ``actions`` (what the environment got), ``rewards``, ``discounts``, ``stage_costs``,
    ``collided``, ``step_times_s`` (the controller call): K rows. ``observations``: each key
    stacked over the K+1 time steps. ``metrics``: :func:`compute_metrics` of the episode."""

    scenario: Scenario
    controller: str
    task: str
    states: np.ndarray
    refs: np.ndarray
    controls: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    discounts: np.ndarray
    stage_costs: np.ndarray
    collided: np.ndarray
    step_times_s: np.ndarray
    observations: dict[str, np.ndarray]
    solver_failures: int
    wall_time_s: float
    metrics: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.controls)

    @property
    def episode_return(self) -> float:
        """The sum of the rewards."""
        return float(self.rewards.sum())

    def summary(self) -> str:
        m = self.metrics
        return (f"{self.controller} on suite task {self.task} ({self.steps} steps): "
                f"return {self.episode_return:.2f}, tracking_error {m['tracking_error']:.3f}, "
                f"cost {m['cost']:.2f}, collisions {m['collisions']}, "
                f"min_clearance {m['min_clearance']:.4f} m")


def rollout(env: Any, controller: Controller, *, observers: tuple[StepObserver, ...] = (),
            progress: bool = False) -> SuiteRollout:
    """Run one episode of ``env`` (a ``tracking.suite`` environment) with ``controller``
    acting on the true pose; return the per-step arrays and the run's metrics.

    The environment is reset here, so its seed (``task_kwargs={"random": seed}``) and the
    episode count decide the noise: the first episode of a fresh environment with seed s
    is the episode of ``tracking run --sim mujoco --seed s``."""
    task = env.task
    if not isinstance(task, Track):
        raise TypeError(f"rollout needs a tracking.suite environment, got task {task!r}")
    scenario = task.scenario
    u_min, u_max = scenario.robot.u_min, scenario.robot.u_max
    physics = env.physics

    start = time.perf_counter()
    controller.reset(scenario)
    ts = env.reset()
    states, controls, actions = [physics.pose()], [], []
    rewards, discounts, costs, collided, times = [], [], [], [], []
    observations = {key: [np.array(v)] for key, v in ts.observation.items()}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(desc=f"{controller.name}/suite", unit="step", leave=False)
    while not ts.last():
        k = len(controls)
        t0 = time.perf_counter()
        u = np.asarray(controller.act(k, states[-1].copy()), dtype=float)
        times.append(time.perf_counter() - t0)
        check_control(controller, k, u, u_min, u_max)
        action = task.action_from_control(u)
        ts = env.step(action)
        states.append(physics.pose())
        controls.append(task.control.copy())
        actions.append(action)
        rewards.append(ts.reward)
        discounts.append(ts.discount)
        costs.append(task.stage_cost)
        collided.append(task.collided)
        for key, v in ts.observation.items():
            observations[key].append(np.array(v))
        for observe in observers:
            observe(k, ts, env, controller)
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - start

    states_a = np.array(states)
    refs = scenario.reference.sample(np.arange(len(states)))
    controls_a = np.array(controls).reshape(-1, 2)
    times_a = np.array(times)
    collided_a = np.array(collided, dtype=bool)
    result = SuiteRollout(
        scenario=scenario, controller=controller.name, task=_task_name(env),
        states=states_a, refs=refs, controls=controls_a,
        actions=np.array(actions).reshape(-1, 2), rewards=np.array(rewards, dtype=float),
        discounts=np.array(discounts, dtype=float), stage_costs=np.array(costs),
        collided=collided_a, step_times_s=times_a,
        observations={key: np.stack(v) for key, v in observations.items()},
        solver_failures=controller.solver_failures, wall_time_s=wall,
    )
    result.metrics = compute_metrics(scenario, states_a, refs, controls_a, times_a, collided_a,
                                     controller.solver_failures)
    return result


def _task_name(env: Any) -> str:
    return env.task.task_name
