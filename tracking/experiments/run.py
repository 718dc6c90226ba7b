"""The run loop: any simulator, any controller, any scenario."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from tracking.controllers import plugins
from tracking.controllers.base import Controller
from tracking.plants.base import Simulator
from tracking.problem.metrics import compute_metrics
from tracking.problem.scenario import Scenario

# Called after every step with (k, state after the step, simulator, controller).
Observer = Callable[[int, np.ndarray, Simulator, Controller], None]


@dataclass
class RunResult:
    """Everything one run produced. ``states`` and ``refs``: K+1 rows (k = 0..K);
    ``controls``, ``step_times_s``, ``collided``: K rows; ``plans[k]``: the controller's
    predicted positions at step k, or None."""

    scenario: Scenario
    controller: str
    sim: str
    noise: bool
    seed: int
    states: np.ndarray
    refs: np.ndarray
    controls: np.ndarray
    step_times_s: np.ndarray
    collided: np.ndarray
    solver_failures: int
    wall_time_s: float
    metrics: dict[str, Any] = field(default_factory=dict)
    plans: list[np.ndarray | None] = field(default_factory=list, repr=False)
    controller_info: dict[str, Any] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.controls)

    def to_json(self) -> dict[str, Any]:
        """The result file (docs/result-file.md), strict JSON: a non-finite figure is
        written as null and its dotted key listed under ``non_finite``."""
        from tracking.core.files import nulled_non_finite

        data, found = nulled_non_finite(self._json())
        data["non_finite"] = found
        return data

    def _json(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario.name,
            "controller": self.controller,
            "sim": self.sim,
            "noise": self.noise,
            "seed": self.seed,
            "steps": self.steps,
            "metrics": self.metrics,
            "robot_radius": self.scenario.robot.radius,
            "scenario_fingerprint": self.scenario.fingerprint(),
            "wall_time_s": self.wall_time_s,
            "controller_info": self.controller_info,
            "counters": self.counters,
        }

    def summary(self) -> str:
        """A short summary in the manner of the report."""
        m = self.metrics
        return "\n".join([
            f"{self.controller} on {self.scenario.name}"
            + (f" with {' '.join(self.scenario.overrides)}" if self.scenario.overrides else "")
            + f" ({self.sim}, noise "
            f"{'on' if self.noise else 'off'}, seed {self.seed}, {self.steps} steps, "
            f"robot radius {self.scenario.robot.radius:.3f} m)",
            f"Total time: {self.wall_time_s:.3f} s",
            f"Average iteration time: {m['step_time_ms']['mean']:.3f} ms "
            f"(median {m['step_time_ms']['median']:.3f}, p99 {m['step_time_ms']['p99']:.3f})",
            f"tracking_error: {m['tracking_error']:.3f}   seed_error: {m['seed_error']:.3f}",
            f"position_rmse: {m['position_rmse']:.4f} m   min_clearance: "
            f"{m['min_clearance']:.4f} m   collisions: {m['collisions']}   "
            f"solver_failures: {m['solver_failures']}",
        ])


def check_control(controller: Controller, k: int, u: Any, u_min: np.ndarray,
                  u_max: np.ndarray) -> np.ndarray:
    """``u`` as 2 finite numbers within the ranges; anything else (a controller's bug, a
    plugin's most often) is a :class:`~tracking.controllers.plugins.ControlError`, one
    line naming the controller, the step and the reason."""
    return plugins.check_control(controller.name, k, u, u_min, u_max)


def check_plant(scenario: Scenario, simulator: Simulator) -> None:
    """Refuse a simulator built for another scenario than the one the run measures."""
    if simulator.scenario is not scenario and simulator.scenario != scenario:
        plant = simulator.scenario
        why = ("robot.radius differs: build both on tracking.plants.plant_scenario()"
               if dataclasses.replace(scenario, robot=plant.robot) == plant else
               f"it was built for scenario {plant.name!r}")
        raise ValueError(f"run(): the {simulator.name} simulator does not run scenario "
                         f"{scenario.name!r}: {why}")


def _steps(K: int, progress: bool, label: str) -> Iterable[int]:
    """The step indices, behind a progress bar when asked."""
    if not progress:
        return range(K)
    return tqdm(range(K), desc=label, unit="step", leave=False)


def run(
    scenario: Scenario,
    simulator: Simulator,
    controller: Controller,
    *,
    seed: int | None = 0,
    observers: Sequence[Observer] = (),
    record_plans: bool = False,
    progress: bool = False,
) -> RunResult:
    """Run ``controller`` on ``simulator`` for the scenario's steps and measure it.

    ``scenario`` is used as given, for the controller and the metrics; it must be the one
    the simulator was built for, so build both on
    ``tracking.plants.plant_scenario(name, scenario)`` (the MuJoCo plant's chassis footprint as
    ``robot.radius``). ``seed`` goes to ``simulator.reset`` (None: a simulator that
    continues its streams, as an environment does)."""
    check_plant(scenario, simulator)
    K = scenario.steps
    refs = scenario.reference.sample(np.arange(K + 1))
    u_min, u_max = scenario.robot.u_min, scenario.robot.u_max
    states = np.zeros((K + 1, 3))
    controls = np.zeros((K, 2))
    times = np.zeros(K)
    collided = np.zeros(K, dtype=bool)
    plans: list[np.ndarray | None] = []

    start = time.perf_counter()
    controller.reset(scenario, simulator.prediction_model())
    state = simulator.reset(seed)
    states[0] = state
    for k in _steps(K, progress, f"{controller.name}/{simulator.name}"):
        t0 = time.perf_counter()
        u = controller.act(k, state.copy())
        times[k] = time.perf_counter() - t0
        u = check_control(controller, k, u, u_min, u_max)
        if record_plans:
            plan = controller.plan()
            plans.append(None if plan is None else np.array(plan))
        controls[k] = u
        state = simulator.step(u)
        controller.applied(u)
        states[k + 1] = state
        collided[k] = simulator.collided
        for observe in observers:
            observe(k, state, simulator, controller)
    wall = time.perf_counter() - start

    result = RunResult(
        scenario=scenario, controller=controller.name, sim=simulator.name,
        noise=simulator.noise, seed=seed, states=states, refs=refs, controls=controls,
        step_times_s=times, collided=collided, solver_failures=controller.solver_failures,
        wall_time_s=wall, plans=plans, controller_info=controller.info(),
        counters=controller.counters(),
    )
    result.metrics = compute_metrics(
        scenario, states, refs, controls, times, collided, controller.solver_failures
    )
    return result
