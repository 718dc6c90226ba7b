"""Options of the GPI solver and controller (``--set gpi.KEY=VALUE``).

The solver options define the discretised problem (grid, controls, penalties, stopping
rule): they are stored in every policy file and hashed into the cache key. The online
options only change how a solved policy is used, so they are not part of that key.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from tracking.core.errors import OptionError

# Fields that change how a policy is used online, not what is solved.
ONLINE_FIELDS = ("policy", "online", "lookahead_v", "lookahead_w", "cache")
# Fields that neither define the problem nor its solution (left out of the cache key).
UNHASHED_FIELDS = (*ONLINE_FIELDS, "max_memory_gb")
# The grid keys. With all of them at their defaults, a grid over ``max_memory_gb`` is
# reduced automatically (tracking.controllers.gpi.problem.fit_grid); setting any of them
# to another value fixes the grid, and one that does not fit is refused.
GRID_FIELDS = ("xy_half_width", "n_xy", "xy_center_spacing", "n_theta", "theta_center_spacing",
               "n_v", "n_w", "noise_band")


@dataclass(frozen=True)
class GPIOptions:
    """Grid, control set, penalties and stopping rule of the GPI solve, then the online use.

    Position-error axes (ex, ey, both alike) span [-xy_half_width, +xy_half_width] with
    ``n_xy`` nodes, ``xy_center_spacing`` apart at zero and stretched (sinh map) towards
    the edges. The heading-error axis is periodic over [-π, π) with ``n_theta`` nodes,
    ``theta_center_spacing`` apart at zero. Controls: ``n_v`` × ``n_w`` evenly spaced
    over the scenario's ``v_range`` × ``w_range``.
    """

    # --- the discretised problem
    xy_half_width: float = 1.5  # [m]
    n_xy: int = 31
    xy_center_spacing: float = 0.05  # [m]
    n_theta: int = 22
    theta_center_spacing: float = 0.12  # [rad]
    n_v: int = 6
    n_w: int = 11
    noise_band: float = 3.0  # Gaussian spread truncated at ± this many σ per axis
    # --- safety and leaving the grid
    # [m] clearance below which the collision penalty ramps up (0: a step). The regression
    # set, seeds 0-4: 0.15 m keeps both plants collision-free (MuJoCo: 2 of 150 runs with a
    # collision at 0.1, 11 of 60 at 0 over seeds 0-1; tracking +5 % against 0.1).
    margin: float = 0.15
    collision_penalty: float = 200.0  # stage cost at zero clearance and below
    far_cost: float = 100.0  # stage cost per step in the absorbing "off the grid" state
    # --- generalized policy iteration
    method: Literal["gpi", "vi"] = "gpi"
    tolerance: float = 1e-3  # stop when the Bellman residual (max-norm) is below this
    max_iterations: int = 60  # improvement steps at most
    eval_sweeps: int = 3  # policy-evaluation sweeps after each improvement (gpi only)
    # estimated memory [GB] a grid may take: a default grid over it is reduced automatically
    # (GRID_REDUCTION), a grid set explicitly is refused
    max_memory_gb: float = 4.0
    # --- online use
    policy: str = ""  # a policy file from `tracking gpi solve`; empty: solve (and cache)
    online: Literal["lookahead", "policy"] = "lookahead"
    lookahead_v: int = 21  # control grid of the online one-step look-ahead
    lookahead_w: int = 41
    cache: bool = True  # keep solved policies under $XDG_CACHE_HOME/tracking/gpi

    def __post_init__(self):
        def need(cond: bool, key: str, reason: str) -> None:
            if not cond:
                raise OptionError(key, f"{reason}, got {getattr(self, key)!r}")

        for key in ("xy_half_width", "xy_center_spacing", "theta_center_spacing", "noise_band",
                    "collision_penalty", "far_cost", "tolerance", "max_memory_gb"):
            v = getattr(self, key)
            need(math.isfinite(v) and v > 0, key, "must be a finite number > 0")
        need(math.isfinite(self.margin) and self.margin >= 0, "margin", "must be >= 0")
        need(self.n_xy >= 3 and self.n_xy % 2 == 1, "n_xy", "must be an odd integer >= 3")
        need(self.n_theta >= 4 and self.n_theta % 2 == 0, "n_theta",
             "must be an even integer >= 4 (so eθ = 0 is a node)")
        need(self.n_v >= 2, "n_v", "must be an integer >= 2")
        need(self.n_w >= 2, "n_w", "must be an integer >= 2")
        need(self.lookahead_v >= 2, "lookahead_v", "must be an integer >= 2")
        need(self.lookahead_w >= 2, "lookahead_w", "must be an integer >= 2")
        need(self.max_iterations >= 1, "max_iterations", "must be an integer >= 1")
        need(self.eval_sweeps >= 0, "eval_sweeps", "must be an integer >= 0")
        # Too many nodes for the centre spacing: blame the key the user moved from its
        # default (the node count when both or neither moved), and give its limit.
        default = {f.name: f.default for f in fields(GPIOptions)}
        uniform = 2.0 * self.xy_half_width / (self.n_xy - 1)
        if self.xy_center_spacing > uniform * (1 + 1e-12):
            if self.n_xy == default["n_xy"] and self.xy_center_spacing != default[
                    "xy_center_spacing"]:
                raise OptionError("xy_center_spacing", f"must be <= {uniform:.4g} m, the "
                                  f"uniform spacing of n_xy = {self.n_xy} nodes over "
                                  f"±{self.xy_half_width:g} m, got {self.xy_center_spacing:g}")
            most = 2 * int(self.xy_half_width / self.xy_center_spacing + 1e-9) + 1
            raise OptionError("n_xy", f"must be <= {most} for nodes at least "
                              f"xy_center_spacing = {self.xy_center_spacing:g} m apart over "
                              f"±{self.xy_half_width:g} m, got {self.n_xy}")
        uniform_th = 2.0 * math.pi / self.n_theta
        if self.theta_center_spacing > uniform_th * (1 + 1e-12):
            if self.n_theta == default["n_theta"] and self.theta_center_spacing != default[
                    "theta_center_spacing"]:
                raise OptionError("theta_center_spacing", f"must be <= {uniform_th:.4g} rad, "
                                  f"the uniform spacing of n_theta = {self.n_theta} nodes, "
                                  f"got {self.theta_center_spacing:g}")
            most = 2 * int(math.pi / self.theta_center_spacing + 1e-9)
            raise OptionError("n_theta", f"must be <= {most} for nodes at least "
                              f"theta_center_spacing = {self.theta_center_spacing:g} rad apart, "
                              f"got {self.n_theta}")

    def solver_dict(self) -> dict[str, Any]:
        """The options that define the solved problem (stored in policy files)."""
        return {k: v for k, v in asdict(self).items() if k not in UNHASHED_FIELDS}

    def solver_hash(self) -> str:
        """A short hash of :meth:`solver_dict`, for cache file names."""
        text = json.dumps(self.solver_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    @classmethod
    def solver_field_names(cls) -> list[str]:
        return [f.name for f in fields(cls) if f.name not in UNHASHED_FIELDS]
