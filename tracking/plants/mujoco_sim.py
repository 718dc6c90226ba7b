"""``--sim mujoco``: the MuJoCo plant (:mod:`tracking.plants.mujoco_plant`, which documents the
control step, the collision and clearance definitions and the noise injection) behind the
:class:`~tracking.plants.base.Simulator` interface.

Build it for the scenario as the plant sees it: ``MujocoSimulator(plant_scenario(sc))``
(:func:`tracking.plants.plant_scenario`), which raises ``robot.radius`` to the footprint.

Controllers plan with :meth:`MujocoSimulator.prediction_model`, the model identified from
this MJCF (:mod:`tracking.plants.identify`, which drives the :class:`MujocoPlant` open loop
and never imports this module): the wheels' torque-limited response to a command change is
in it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.core.errors import OptionError
from tracking.plants.base import Simulator
from tracking.plants.identify import identified
from tracking.plants.mujoco_plant import MujocoPlant, check_plant_scenario, plant_scenario
from tracking.plants.prediction import PlantModel
from tracking.plants.world import SCENE_XML
from tracking.problem.scenario import Scenario

FrameHook = Callable[["MujocoSimulator"], None]


@dataclass(frozen=True)
class MujocoOptions:
    """``--set mujoco.KEY=VALUE`` options."""

    timestep: float | None = None  # physics step [s]; None: the model's (5 ms)

    def __post_init__(self):
        if self.timestep is not None and not 0.0 < self.timestep <= 0.05:
            raise OptionError("timestep", f"must be in (0, 0.05] s, got {self.timestep}")


class MujocoSimulator(Simulator):
    """The differential-drive robot in MuJoCo. ``model``/``data`` are public for renderers
    and diagnostics; ``wheels`` is the mapper built from the model; ``geoms`` classifies
    geoms (robot, obstacles, walls)."""

    name = "mujoco"
    Options = MujocoOptions

    def __init__(self, scenario: Scenario, noise: bool = True,
                 options: MujocoOptions | None = None, scene_xml: str | Path = SCENE_XML):
        super().__init__(scenario, noise, options)
        check_plant_scenario(scenario, "MujocoSimulator")
        self.scene_xml = scene_xml
        self.plant = MujocoPlant.build(scenario, self.options.timestep, scene_xml)
        self.model = self.plant.model
        self.data = self.plant.data
        self.substeps = self.plant.substeps
        self.wheels = self.plant.wheels
        self.geoms = self.plant.geoms
        self._hooks: list[list] = []  # [period_s, next frame index, callback]

    @classmethod
    def plant_scenario(cls, scenario: Scenario) -> Scenario:
        """The scenario as this plant realises it
        (:func:`tracking.plants.mujoco_plant.plant_scenario`: ``robot.radius`` at least the
        footprint radius)."""
        return plant_scenario(scenario)

    @property
    def contact_substeps(self) -> int:
        """Physics states of the last control step in contact with the arena."""
        return self.plant.contact_substeps

    # ------------------------------------------------------------------ interface

    def reset(self, seed: int = 0) -> np.ndarray:
        self.rng = np.random.default_rng(seed)
        self.plant.reset()
        self.collided = False
        for hook in self._hooks:
            hook[1] = 0
        self._run_hooks()
        return self.pose()

    def step(self, u: np.ndarray) -> np.ndarray:
        self.plant.command(u)
        self.plant.after_substep = self._run_hooks if self._hooks else None
        self.plant.advance()
        hits = self.plant.finish(self.sample_noise() if self.noise else None)
        self.collided = hits > 0
        return self.pose()

    def prediction_model(self) -> PlantModel:
        """The model identified from this plant's compiled MJCF (:mod:`tracking.plants.identify`):
        the unicycle with the wheels' torque-limited response, fitted once per model and
        cached."""
        return identified(self.scenario, self.options.timestep, self.scene_xml).model

    # ------------------------------------------------------------------ the pieces

    @property
    def footprint_radius(self) -> float:
        """Radius [m] of the bumper about the tracked point
        (:func:`tracking.plants.world.footprint_radius`): 0.1 m for models/diffdrive.xml.
        ``self.scenario.robot.radius`` is at least this."""
        return self.plant.footprint_radius

    def pose(self) -> np.ndarray:
        """(x, y, θ) of the chassis frame (mid-axle), θ wrapped to [-π, π)."""
        return self.plant.pose()

    def inject_pose_noise(self, w: np.ndarray) -> None:
        """Move the chassis by (Δx, Δy, Δθ) as the noise does (:meth:`MujocoPlant.inject`),
        derived quantities brought up to date."""
        self.plant.inject(w)
        self.plant.finish()

    def wheel_speeds(self) -> np.ndarray:
        """Measured (ω_left, ω_right) [rad/s] of the wheel joints."""
        return self.plant.wheel_speeds()

    def twist(self) -> np.ndarray:
        """Measured body twist (v, ω): forward speed of the chassis frame [m/s] and yaw rate
        [rad/s], from the physics state (not from the wheels)."""
        return self.plant.twist()

    def add_frame_hook(self, period_s: float, callback: FrameHook) -> None:
        """Call ``callback(self)`` at physics times 0, period, 2·period, … (the first
        physics step at or past each), from inside the physics loop: for videos of the real
        motion between control steps. Times restart at each ``reset``."""
        if period_s <= 0:
            raise ValueError(f"frame period must be > 0, got {period_s}")
        self._hooks.append([float(period_s), 0, callback])

    def _run_hooks(self) -> None:
        now = self.data.time + 0.5 * self.model.opt.timestep
        for hook in self._hooks:
            while hook[1] * hook[0] <= now:
                hook[2](self)
                hook[1] += 1

    def close(self) -> None:
        self._hooks.clear()
