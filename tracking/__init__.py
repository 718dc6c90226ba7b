"""Safe trajectory tracking of a differential-drive robot: scenarios, simulators
(kinematic, MuJoCo), controllers (baseline, CEC, GPI), metrics, plots and videos.

The package's folders are its layers, each importing only those below it (checked by
import-linter, ``[tool.importlinter]`` in pyproject.toml)::

    interfaces    cli, the dm_control suite, the Gymnasium environments
    experiments   the run loop, sweeps, tuning, benchmarks, the --set options registry
    output        video rendering, plots
    controllers   baseline, CEC, GPI, the safety filter
    plants        the simulators, the MuJoCo plant and its world, prediction models
    problem       scenarios, references, dynamics and cost, metrics
    core          errors, option dataclasses, file rules

The names most scripts need are importable from here (``from tracking import run,
make_controller, make_simulator, plant_scenario, load_scenario``); they load on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from tracking.core.errors import OptionError, ScenarioError, UserError
from tracking.problem.scenario import Scenario, load_scenario

__version__ = "0.1.0"

# name -> module that defines it, imported on first access (PEP 562), so `import tracking`
# stays light and the layers below never import the ones above.
_LAZY: dict[str, str] = {
    "run": "tracking.experiments.run",
    "RunResult": "tracking.experiments.run",
    "make_controller": "tracking.controllers",
    "Controller": "tracking.controllers.base",
    "make_simulator": "tracking.plants",
    "plant_scenario": "tracking.plants",
    "Simulator": "tracking.plants.base",
    "suite": "tracking.interfaces",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = importlib.import_module(_LAZY[name])
        return getattr(module, name) if name != "suite" else importlib.import_module(
            "tracking.interfaces.suite")
    raise AttributeError(f"module 'tracking' has no attribute {name!r}")


__all__ = ["OptionError", "Scenario", "ScenarioError", "UserError", "__version__",
           "load_scenario", *_LAZY]
