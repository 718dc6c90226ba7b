"""The controller interface: one run loop drives any implementation."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from tracking.plants.prediction import EulerModel, PlantModel
from tracking.problem.scenario import Scenario


@dataclass(frozen=True)
class NoOptions:
    """For controllers without options."""


class Controller(ABC):
    """A feedback policy. ``reset(scenario)`` prepares it for a run (build solvers, load
    tables); ``act(k, state)`` returns ``(v, ω)`` inside the scenario's control ranges for
    step ``k`` and the measured state ``(px, py, θ)``.

    ``model`` is the prediction model of the plant the controller was reset for; a
    controller that predicts uses it, never a model of its own.

    ``u_prev`` is the command that was applied over the last period (at rest, the
    control box's point nearest zero, before the first step). The loop that drives the
    controller owns it: after each step it calls :meth:`applied` with the command the plant
    received, which may differ from the one ``act`` returned (a safety filter
    intervened). A controller whose prediction depends on the previous command reads
    ``self.u_prev``; it keeps no tracker of its own.

    ``solver_failures`` counts calls that fell back to a safe control. ``plan()`` gives the
    predicted positions over the horizon (N, 2) for plots and videos, or None.
    """

    name: ClassVar[str]
    Options: ClassVar[type] = NoOptions
    #: True when the controller keeps clear of obstacles and walls itself (the safety
    #: filter then keeps no extra margin of its own, see tracking.controllers.clearance)
    avoids_obstacles: ClassVar[bool] = False
    #: True once a safety filter (a :class:`Wrapper`) is around this controller
    filtered: bool = False

    def __init__(self, options: Any = None):
        self.options = options if options is not None else self.Options()
        self.solver_failures = 0
        self.scenario: Scenario | None = None
        self.u_prev = np.zeros(2)

    def reset(self, scenario: Scenario, model: PlantModel | None = None) -> None:
        """Prepare a run of ``scenario`` on a plant whose prediction model is ``model``
        (:meth:`tracking.plants.base.Simulator.prediction_model`; None: the kinematic plant's,
        the report's Euler step)."""
        self.scenario = scenario
        self.model = model if model is not None else EulerModel()
        self.solver_failures = 0
        self.u_prev = np.clip(np.zeros(2), scenario.robot.u_min, scenario.robot.u_max)

    def applied(self, u: np.ndarray) -> None:
        """The loop's word that ``u`` was applied over the period just simulated: the
        previous command of the next :meth:`act`. A wrapper (the safety filter) passes it
        on to the controller it wraps."""
        self.u_prev = np.array(u, dtype=float)

    @abstractmethod
    def act(self, k: int, state: np.ndarray) -> np.ndarray:
        """The control ``(v, ω)`` to apply at step ``k`` from ``state``."""

    def plan(self) -> np.ndarray | None:
        return None

    def info(self) -> dict[str, Any]:
        """Extra figures for the result file (solver statistics and the like)."""
        return {}

    def counters(self) -> dict[str, int]:
        """Events of the run worth counting apart from failures (``recoveries`` of GPI off
        its grid, ``interventions`` of the safety filter): the result file's ``counters``."""
        return {}


class Wrapper(Controller):
    """A controller around another one (the safety filters): it takes the wrapped
    controller's name (result files and sweeps keep saying ``baseline``, ``cec``, ...),
    resets it, passes the applied command on, reports its solver failures and plan, and adds
    its own ``interventions`` to the counters. A subclass chooses the control in ``act``."""

    def __init__(self, inner: Controller, options: Any = None):
        super().__init__(options)
        self.inner = inner
        inner.filtered = True
        self.name = inner.name  # type: ignore[misc]  # the wrapped controller's name
        self.interventions = 0

    def reset(self, scenario: Scenario, model: PlantModel | None = None) -> None:
        super().reset(scenario, model)
        self.inner.reset(scenario, model)
        self.interventions = 0

    @property
    def solver_failures(self) -> int:  # type: ignore[override]
        return self.inner.solver_failures

    @solver_failures.setter
    def solver_failures(self, value: int) -> None:
        if hasattr(self, "inner"):
            self.inner.solver_failures = value

    def applied(self, u: np.ndarray) -> None:
        """The command the plant received (the wrapper's, when it intervened) becomes the
        previous command of the wrapper and of the wrapped controller alike."""
        super().applied(u)
        self.inner.applied(u)

    def plan(self) -> np.ndarray | None:
        return self.inner.plan()

    def counters(self) -> dict[str, int]:
        return {**self.inner.counters(), "interventions": self.interventions}

