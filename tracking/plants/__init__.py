"""Simulators, by name. Each kind is one module; the registry imports it when asked."""

from __future__ import annotations

import importlib
from typing import Any

from tracking.core.errors import UserError
from tracking.core.options import build_options
from tracking.plants.base import Simulator
from tracking.problem.scenario import Scenario

SIMULATORS: dict[str, str] = {
    "kinematic": "tracking.plants.kinematic:KinematicSimulator",
    "mujoco": "tracking.plants.mujoco_sim:MujocoSimulator",
}


def simulator_class(name: str) -> type[Simulator]:
    if name not in SIMULATORS:
        raise UserError(f"--sim: unknown simulator {name!r} (choose from {', '.join(SIMULATORS)})")
    module, _, attr = SIMULATORS[name].partition(":")
    return getattr(importlib.import_module(module), attr)


def plant_scenario(name: str, scenario: Scenario) -> Scenario:
    """The scenario as simulator ``name`` realises it (:meth:`Simulator.plant_scenario`): the
    named step before building that simulator, so the caller sees and keeps the problem the
    plant, the controller and the metrics share (MuJoCo: ``robot.radius`` raised to the
    chassis footprint)."""
    return simulator_class(name).plant_scenario(scenario)


def make_simulator(
    name: str, scenario: Scenario, noise: bool = True, options: dict[str, Any] | None = None
) -> Simulator:
    """Build simulator ``name`` for ``scenario`` (as :func:`plant_scenario` gives it);
    ``options`` are its ``--set name.KEY`` values."""
    cls = simulator_class(name)
    return cls(scenario, noise=noise, options=build_options(cls.Options, name, options))


__all__ = ["SIMULATORS", "Simulator", "make_simulator", "plant_scenario", "simulator_class"]
