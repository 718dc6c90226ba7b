"""The controller interface: one run loop drives any implementation."""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from tracking.core.errors import UserError
from tracking.plants.prediction import EulerModel, PlantModel
from tracking.problem.scenario import Scenario


class ControlError(UserError, RuntimeError):
    """A controller returned a control the plant cannot take: a controller's bug, shown
    as one line (a RuntimeError too, as it was before plugins)."""


def check_control(name: str, k: int, u: Any, u_min: np.ndarray,
                  u_max: np.ndarray) -> np.ndarray:
    """``u`` as an array of 2 finite numbers within ``[u_min, u_max]`` (1e-9 of slack);
    anything else is a :class:`ControlError` naming controller ``name``, step and reason."""
    where = f"controller {name} at step {k}"
    try:
        arr = np.asarray(u, dtype=float)
    except (TypeError, ValueError):
        raise ControlError(f"{where}: returned {u!r}, not numbers (v, ω)") from None
    if arr.shape != (2,):
        raise ControlError(f"{where}: returned a control of shape {arr.shape}, "
                           "expected 2 numbers (v, ω)")
    v, w = float(arr[0]), float(arr[1])  # plain numbers: every step of every run
    if not (math.isfinite(v) and math.isfinite(w)):
        raise ControlError(f"{where}: returned {arr.tolist()}, not a finite control")
    if (v < float(u_min[0]) - 1e-9 or w < float(u_min[1]) - 1e-9
            or v > float(u_max[0]) + 1e-9 or w > float(u_max[1]) + 1e-9):
        raise ControlError(f"{where}: returned (v, ω) = {arr.tolist()}, outside the "
                           f"control box [{np.asarray(u_min).tolist()}, "
                           f"{np.asarray(u_max).tolist()}]")
    return arr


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
    its own ``interventions`` to the counters. A subclass chooses the control in
    :meth:`filter`; ``filter_times`` holds the time of each step's :meth:`filter` alone
    (the wrapped controller's ``act`` left out), summarized by :meth:`filter_ms`."""

    def __init__(self, inner: Controller, options: Any = None):
        super().__init__(options)
        self.inner = inner
        inner.filtered = True
        self.name = inner.name  # type: ignore[misc]  # the wrapped controller's name
        self.interventions = 0
        self.filter_times: list[float] = []  # [s] a step

    def reset(self, scenario: Scenario, model: PlantModel | None = None) -> None:
        super().reset(scenario, model)
        self.inner.reset(scenario, model)
        self.interventions = 0
        self.filter_times = []

    def act(self, k: int, state: np.ndarray) -> np.ndarray:
        # the wrapped controller's control is checked before it is filtered (a plugin's
        # NaN or wrong shape is one line naming it, not an error inside the filter)
        robot = self.scenario.robot
        nominal = check_control(self.inner.name, k, self.inner.act(k, state),
                                robot.u_min, robot.u_max)
        start = time.perf_counter()
        u = self.filter(np.asarray(state, dtype=float), nominal, k)
        self.filter_times.append(time.perf_counter() - start)
        return u

    @abstractmethod
    def filter(self, state: np.ndarray, nominal: np.ndarray, k: int = 0) -> np.ndarray:
        """The control to apply at step ``k`` from ``state`` where the wrapped controller
        asks for ``nominal`` (checked: 2 finite numbers within the box)."""

    def safety_info(self, **extra: Any) -> dict[str, Any]:
        """The wrapped controller's ``info()`` with this filter's ``safety`` table: its
        margin, interventions and own time a step, and ``extra``."""
        return {**self.inner.info(),
                "safety": {"filter": True, "margin": self.margin,
                           "interventions": self.interventions,
                           "filter_ms": self.filter_ms(), **extra}}

    def filter_ms(self) -> dict[str, float]:
        """The filter's own time a step [ms] over the run: median, p99 and mean."""
        t = np.asarray(self.filter_times or [0.0]) * 1e3
        return {"median": float(np.median(t)), "p99": float(np.percentile(t, 99)),
                "mean": float(t.mean())}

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

