"""Safe trajectory tracking of a differential-drive robot: scenarios, simulators
(kinematic, MuJoCo), controllers (baseline, CEC, GPI), metrics, plots and videos."""

from tracking.errors import OptionError, ScenarioError, UserError
from tracking.scenario import Scenario, load_scenario

__version__ = "0.1.0"

__all__ = ["OptionError", "Scenario", "ScenarioError", "UserError", "load_scenario", "__version__"]
