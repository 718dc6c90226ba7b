"""The simulator interface: one run loop drives any implementation."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from tracking.plants.prediction import EulerModel, PlantModel
from tracking.problem.scenario import Scenario


def draw_noise(rng: np.random.Generator, sigma) -> np.ndarray:
    """One draw of the state noise w ~ N(0, diag(σ)²) from ``rng``: the one definition the
    simulators and the dm_control suite share, so one seed gives one noise sequence."""
    return rng.normal(0.0, 1.0, 3) * np.asarray(sigma)


@dataclass(frozen=True)
class NoOptions:
    """For implementations without options."""


class Simulator(ABC):
    """A plant: ``reset(seed)`` gives the start state, ``step(u)`` advances one control
    period ``scenario.dt`` and gives the new state ``(px, py, θ)``, θ wrapped to [-π, π).

    ``scenario`` is the problem the plant was built for: the caller's scenario after the
    plant's own adjustment, :meth:`plant_scenario` (a plant with a body raises
    ``robot.radius`` to its footprint: MuJoCo does). The run loop takes that scenario from
    the caller and checks that it is the simulator's.

    After each ``step``, ``collided`` says whether the robot touched an obstacle or a wall
    during that step. Noise, when on, comes from a numpy Generator seeded in ``reset``, so
    one seed gives one run, bit for bit.
    """

    name: ClassVar[str]
    Options: ClassVar[type] = NoOptions

    def __init__(self, scenario: Scenario, noise: bool = True, options: Any = None):
        self.scenario = scenario
        self.noise = noise
        self.options = options if options is not None else self.Options()
        self.collided = False
        self.rng = np.random.default_rng(0)

    @classmethod
    def plant_scenario(cls, scenario: Scenario) -> Scenario:
        """The scenario as this plant realises it; build the simulator, the controller and
        the metrics on it. The kinematic plant takes it as it is."""
        return scenario

    @abstractmethod
    def reset(self, seed: int = 0) -> np.ndarray:
        """Put the robot at the scenario's start and seed the noise."""

    @abstractmethod
    def step(self, u: np.ndarray) -> np.ndarray:
        """Apply ``u = (v, ω)`` for one control period; return the new state."""

    def prediction_model(self) -> PlantModel:
        """The discrete model that predicts this plant (:mod:`tracking.plants.prediction`), which
        controllers plan with. The default is the report's Euler step."""
        return EulerModel()

    def sample_noise(self) -> np.ndarray:
        """One draw of w ~ N(0, diag(σ)²), or zeros with noise off."""
        if not self.noise:
            return np.zeros(3)
        return draw_noise(self.rng, self.scenario.noise.sigma)

    def close(self) -> None:  # noqa: B027 - an optional hook, not abstract
        """Release resources (renderers, models)."""
