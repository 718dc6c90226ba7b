"""Drive a suite environment with one of the project's controllers, through the one run loop.

:class:`EnvironmentSimulator` is a :class:`tracking.plants.base.Simulator` backed by a suite
environment: ``reset`` is the environment's reset, ``step(u)`` turns (v, ω) into the task's
action (normalised or not) and steps the environment, and the state it returns is the
robot's true pose. :func:`rollout` runs :func:`tracking.experiments.run.run` on it, so the episode's
arrays and metrics are the ones ``tracking run`` computes, and adds what the environment
gave: actions, rewards, discounts, stage costs, observations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from tracking.controllers.base import Controller
from tracking.experiments.run import run
from tracking.interfaces.suite.task import Track
from tracking.plants.base import Simulator
from tracking.problem.scenario import Scenario

# Called after every step with (k, time step, env, controller).
StepObserver = Callable[[int, Any, Any, Controller], None]


class EnvironmentSimulator(Simulator):
    """A suite environment as a simulator. ``scenario`` is the task's (the MuJoCo plant's
    view) with the duration of the environment's episode; ``reset(seed)`` reseeds the
    task's random start and noise (:meth:`Track.reseed`) unless ``seed`` is None, which
    lets the environment's ``random`` go on from episode to episode. ``time_step`` is the last
    ``dm_env.TimeStep``; ``records`` what each step gave."""

    name = "suite"

    def __init__(self, env: Any):
        task = env.task
        if not isinstance(task, Track):
            raise TypeError(f"needs a tracking.interfaces.suite environment, got task {task!r}")
        if not np.isfinite(task.episode_steps):
            raise ValueError("the environment has no time limit: a run needs whole episodes")
        sc = task.scenario
        steps = int(task.episode_steps)
        if steps != sc.steps:
            sc = replace(sc, time=replace(sc.time, duration=steps * sc.dt))
        super().__init__(sc, noise=task.noise)
        self.env = env
        self.task = task
        self.physics = env.physics
        self.time_step: Any = None
        self.records: dict[str, list] = {}

    def prediction_model(self):
        """The MuJoCo plant's identified model (:mod:`tracking.plants.identify`), for the physics
        timestep of this environment: controllers plan as they do on ``--sim mujoco``."""
        from tracking.plants.identify import identified

        # The same fingerprint as the simulator's when the timestep is the model's own.
        return identified(self.scenario, float(self.physics.model.opt.timestep)).model

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self.task.reseed(seed)
        self.time_step = self.env.reset()
        self.rng = self.task.noise_rng  # the episode's noise stream, drawn at the reset
        self.collided = False
        self.records = {"actions": [], "rewards": [], "discounts": [], "stage_costs": [],
                        "observations": [self._observation()]}
        return self.physics.pose()

    def step(self, u: np.ndarray) -> np.ndarray:
        if self.time_step is None or self.time_step.last():
            raise RuntimeError("the episode has ended: reset first")
        action = self.task.action_from_control(u)
        self.time_step = ts = self.env.step(action)
        self.collided = self.task.collided
        r = self.records
        r["actions"].append(action)
        r["rewards"].append(ts.reward)
        r["discounts"].append(ts.discount)
        r["stage_costs"].append(self.task.stage_cost)
        r["observations"].append(self._observation())
        return self.physics.pose()

    def _observation(self) -> dict[str, np.ndarray]:
        return {key: np.array(v) for key, v in self.time_step.observation.items()}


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


def rollout(env: Any, controller: Controller, *, seed: int | None = None,
            observers: tuple[StepObserver, ...] = (), progress: bool = False) -> SuiteRollout:
    """Run one episode of ``env`` (a ``tracking.interfaces.suite`` environment) with ``controller``
    acting on the true pose, by :func:`tracking.experiments.run.run` on an
    :class:`EnvironmentSimulator`; return the per-step arrays and the run's metrics.

    The environment is reset here. With ``seed`` None its own streams decide the start and
    the noise (``task_kwargs={"random": s}`` and the episode count); with a seed they start
    anew from it. With a fixed start (``random_start=False``), the first episode with seed
    s is the run of ``tracking run --sim mujoco --seed s``."""
    sim = EnvironmentSimulator(env)
    wrapped = [lambda k, _state, s, c, observe=observe: observe(k, s.time_step, s.env, c)
               for observe in observers]
    res = run(sim.scenario, sim, controller, seed=seed, observers=wrapped, progress=progress)
    rec = sim.records
    return SuiteRollout(
        scenario=res.scenario, controller=res.controller, task=env.task.task_name,
        states=res.states, refs=res.refs, controls=res.controls,
        actions=np.array(rec["actions"], dtype=float).reshape(-1, 2),
        rewards=np.array(rec["rewards"], dtype=float),
        discounts=np.array(rec["discounts"], dtype=float),
        stage_costs=np.array(rec["stage_costs"], dtype=float),
        collided=res.collided, step_times_s=res.step_times_s,
        observations={key: np.stack([o[key] for o in rec["observations"]])
                      for key in rec["observations"][0]},
        solver_failures=res.solver_failures, wall_time_s=res.wall_time_s,
        metrics=res.metrics,
    )
