"""Tuning with Optuna: a study over ``--set`` keys whose trials are sweeps (seeds ×
scenarios) run by the sweep engine; see :mod:`tracking.experiments.tune.study`. Needs the ``tune``
extra (``pip install 'tracking[tune]'``)."""

from __future__ import annotations

from tracking.experiments.tune.space import Param, parse_space
from tracking.experiments.tune.study import (
           TuneSpec,
           collision_penalty,
           error_bound,
           run_study,
           score,
)

__all__ = ["Param", "TuneSpec", "collision_penalty", "error_bound", "parse_space",
           "run_study", "score"]
