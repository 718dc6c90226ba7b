"""CEC's settings (``--set cec.KEY=VALUE``); what each obstacle distance means is
written once, in :class:`tracking.controllers.clearance.ClearancePolicy`."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from tracking.core.errors import OptionError

SOLVERS = ("auto", "sqp", "ipopt", "fatrop", "rti")
HESSIANS = ("auto", "exact", "gauss-newton")
AUTO_ON_OFF = ("auto", "on", "off")  # codegen, rti_full_near
COSTS_TO_GO = ("euclidean", "geodesic", "gpi")
MAX_HORIZON = 50  # steps; the NLP's size and the time per step grow with it
# cec.margin=-1 by plant (seeds 0-4, noise on, filter off, measured). The report's plant:
# 0.15 (~3.7 sigma of the default noise); 0.10 let 8 of the regression set's 150 runs
# touch against none (37.6 against 39.9). MuJoCo, whose footprint (0.1 m) is in every pad
# already: 0.10 tracked the regression set 46.8 against 0.15's 50.5 (1 run of 150
# touching against 2), 30 new mixed scenarios 79.8 against 80.2 (33 of 150 against 34;
# better in every family but clutter) and the default scenario 51.4 against 54.8 (seeds
# 0-19, none touching); checked on the held-out set before adopting it: 64.6 against 66.9,
# 19 runs of 150 touching against 18 (191 contact steps against 199). Under a safety
# filter 0.15 on both plants: the probability filter's set keeps more room than a 0.10 plan,
# and replaced every step CEC tracked the default scenario on MuJoCo 256.8 against 95.8
# (seeds 0-19; the regression set level, 59.3 against 60.8).
MARGIN_STEPPED = 0.15
MARGIN_SWEPT = 0.10


@dataclass(frozen=True)
class CecOptions:
    """Controller settings (``--set cec.KEY=VALUE``); the problem's numbers (cost weights,
    control limits, obstacles) come from the scenario."""

    horizon: int = 10  # T, control steps predicted
    # The obstacle distances: their meaning is ClearancePolicy's (controllers/clearance.py).
    # The planning margin [m]; -1: by plant (:meth:`for_plant`), MARGIN_SWEPT on one that
    # moves continuously (MuJoCo) without a safety filter, else MARGIN_STEPPED.
    margin: float = -1.0
    slack_penalty: float = 1e4  # ρ, cost per metre of constraint violation (exact L1)
    # auto: rti (on MuJoCo with FATROP near obstacles), else fatrop (auto_solver below)
    solver: Literal["auto", "sqp", "ipopt", "fatrop", "rti"] = "auto"
    # The Hessian: exact (auto), or the cost's alone (gauss-newton: cheaper on an RK4
    # model, less robust).
    hessian: Literal["auto", "exact", "gauss-newton"] = "auto"
    dual_tol: float = -1.0  # SQP's dual tolerance; <= 0: tol, or GN_DUAL_TOL with Gauss-Newton
    max_iter: int = 30  # solver iterations per step
    # solver=rti (controllers/cec/rti.py): Gauss-Newton QPs a step at most (fewer when one
    # moves no control more than rti_tol), each step chosen by the merit (line search) or
    # taken whole. MuJoCo regression set, seeds 0-4, against FATROP's 46.8 (1 run of 150
    # touching): 6 with the merit 48.05 (1), 3 with it 48.6 (none touching), 2 with it
    # 48.9 (3), 3 whole steps 49.7 (1), 1 whole step 55.0 (2); kinematic 40.11 with 6,
    # 40.42 with 3, FATROP 39.89 (none touching), measured. 10 did not track the held-out
    # set better than 6 (MuJoCo 64.93 against 64.87) at a 1.3x median step.
    rti_iterations: int = 6
    rti_tol: float = 1e-3  # ... fewer when a QP moves no control more than this
    rti_line_search: bool = True
    # ... and where its last QP still moved a control more than this, FATROP's full solve
    # from its iterate (0: never; 0.05 on the six scenarios where RTI lost most: 49.2
    # against 50.8 without, FATROP 46.2, for a median step 1.4x).
    rti_fallback: float = 0.0
    # ... and where it matters, FATROP's full solve in place of the iteration: on a step
    # whose last plan (or the robot) comes within rti_near [m] of an obstacle's or wall's
    # clearance (footprint, margin and the tightening band). auto: on a plant that moves
    # continuously (MuJoCo: see auto_solver), off on the kinematic plant (the iteration
    # alone tracks there as FATROP does).
    rti_full_near: Literal["auto", "on", "off"] = "auto"
    rti_near: float = 0.0
    tol: float = 1e-4  # optimality tolerance (SQP: primal and dual; IPOPT: tol)
    feasibility_tol: float = 1e-6  # largest constraint violation of a usable early stop
    constrain_final: bool = False  # also constrain the final predicted position p_T
    warm_start: bool = True  # start from the previous solution shifted by one step
    rescue: bool = True  # IPOPT from a cold start: first step and last retry of a failed one
    # Points inside each step's swept path kept clear of obstacles; -1: 1 on a plant that
    # moves continuously (MuJoCo), 0 on the report's plant, judged at the samples.
    path_points: int = -1
    # Parked inside the margin (plans that stand still there for ESCAPE_AFTER steps):
    # solve again from turn-away-then-drive guesses and keep the cheapest solution.
    escape: bool = True
    escape_margin: float = -1.0  # [m] the escape band; -1: the tightening's largest
    # A solution whose first step runs into an obstacle or wall is solved again, then
    # replaced by a stop turning as planned (``vetoes``, ``stops``).
    veto: bool = True
    chance_eps: float = 1e-3  # the chance tightening's ε (0: off) ...
    chance_stages: int = 3  # ... and its S
    # The tightening's band beyond the margin: a stage inside it pays this per metre
    # (exact L1). At slack_penalty's 1e4 it is as hard as the margin. 10 made it soft:
    # noise off, 23 of 60 scenarios (regression and held-out, kinematic) tracked over 5 %
    # worse than with no tightening, against 41 hard; noisy, the regression set tracked
    # 41.3 against 47.1 with 3 runs of 90 touching against 2; but in MuJoCo gen-11-006
    # tracked 108 against 73 (measured), so the default stays hard.
    chance_penalty: float = 1e4
    # The NLP's functions as compiled C, cached on disk (controllers/cec/compiled.py):
    # auto compiles where it pays, the FATROP solve (3.8 against 11.2 ms a step
    # interpreted on MuJoCo, for ~30 s of compile once per new problem shape); on
    # compiles every solver (IPOPT ~1.5x faster on MuJoCo; no gain on the Euler model);
    # off compiles nothing. Compiling needs a C compiler and the exact Hessian.
    codegen: Literal["auto", "on", "off"] = "auto"
    # The cost-to-go: geodesic (the cost's targets moved along the shortest path around a
    # blocking obstacle, controllers/cec/guidance.py), euclidean (the report's terminal
    # cost) or gpi (GPI's value function as the terminal cost, controllers/cec/
    # cost_to_go.py). Geodesic by default: on the regression set it tracked 52.1 against
    # 53.6 on MuJoCo (seeds 0-1, 0 runs with a collision against 1) and 40.0 against 40.2
    # on the kinematic plant (seeds 0-4), and the default scenario is the same on both
    # plants (no guided step, seeds 0-4), measured.
    cost_to_go: Literal["euclidean", "geodesic", "gpi"] = "geodesic"
    guidance_resolution: float = 0.05  # [m] the geodesic's grid
    # A virtual target only where the way round is this much longer than the straight line
    # (a share of it); shorter detours are left to the Euclidean cost's gradient.
    guidance_detour: float = 0.3
    # ... or where the way round leaves at more than this angle [deg] from the straight
    # line: a plan pressed against an obstacle with the reference behind it, where the
    # Euclidean gradient points into the obstacle, however short the detour (180: off).
    guidance_angle: float = 180.0
    # Obstacles the NLP constrains at each step: the nearest this many to the robot (all of
    # them when there are no more); the first step is checked against every one (veto).
    max_obstacles: int = 8

    def __post_init__(self):
        if self.horizon < 1:
            raise OptionError("horizon", f"must be >= 1, got {self.horizon}")
        if self.horizon > MAX_HORIZON:
            raise OptionError("horizon", f"must be <= {MAX_HORIZON} steps (the NLP and its "
                              f"time per step grow with it), got {self.horizon}")
        if not np.isfinite(self.margin) or (self.margin < 0 and self.margin != -1):
            raise OptionError("margin", f"must be >= 0 [m], or -1 (by plant), got {self.margin}")
        if not np.isfinite(self.chance_penalty) or self.chance_penalty < 0:
            raise OptionError("chance_penalty", f"must be a finite number >= 0, "
                              f"got {self.chance_penalty}")
        if not np.isfinite(self.slack_penalty) or self.slack_penalty <= 0:
            raise OptionError("slack_penalty", f"must be > 0, got {self.slack_penalty}")
        if not np.isfinite(self.dual_tol):
            raise OptionError("dual_tol", f"must be a finite number, got {self.dual_tol}")
        if self.solver not in SOLVERS:
            raise OptionError("solver", f"must be one of {', '.join(SOLVERS)}, "
                              f"got {self.solver!r}")
        if self.codegen not in AUTO_ON_OFF:
            raise OptionError("codegen", f"must be one of {', '.join(AUTO_ON_OFF)}, "
                              f"got {self.codegen!r}")
        if self.cost_to_go not in COSTS_TO_GO:
            raise OptionError("cost_to_go", f"must be one of {', '.join(COSTS_TO_GO)}, "
                              f"got {self.cost_to_go!r}")
        if not (np.isfinite(self.guidance_resolution) and
                0.01 <= self.guidance_resolution <= 0.5):
            raise OptionError("guidance_resolution", f"must be in [0.01, 0.5] [m], "
                              f"got {self.guidance_resolution}")
        if not (np.isfinite(self.guidance_detour) and self.guidance_detour >= 0):
            raise OptionError("guidance_detour", f"must be a finite number >= 0, "
                              f"got {self.guidance_detour}")
        if not (np.isfinite(self.guidance_angle) and 0 <= self.guidance_angle <= 180):
            raise OptionError("guidance_angle", f"must be an angle in degrees in [0, 180], "
                              f"got {self.guidance_angle}")
        if self.max_obstacles < 1:
            raise OptionError("max_obstacles", f"must be >= 1, got {self.max_obstacles}")
        if self.max_iter < 1:
            raise OptionError("max_iter", f"must be >= 1, got {self.max_iter}")
        if not -1 <= self.path_points <= 8:
            raise OptionError("path_points", f"must be in -1..8 (-1: by plant), "
                              f"got {self.path_points}")
        if not (np.isfinite(self.chance_eps) and 0.0 <= self.chance_eps < 0.5):
            raise OptionError("chance_eps", f"must be in [0, 0.5) (0: no tightening), "
                              f"got {self.chance_eps}")
        if not (np.isfinite(self.escape_margin) and
                (self.escape_margin >= 0 or self.escape_margin == -1)):
            raise OptionError("escape_margin", f"must be >= 0 [m], or -1 (the tightening's "
                              f"largest), got {self.escape_margin}")
        if self.chance_stages < 1:
            raise OptionError("chance_stages", f"must be >= 1, got {self.chance_stages}")
        for key in ("tol", "feasibility_tol"):
            value = getattr(self, key)
            if not np.isfinite(value) or value <= 0:
                raise OptionError(key, f"must be > 0, got {value}")
        self._check_solver()

    def _check_solver(self) -> None:
        """The Hessian, the real-time iteration's settings, and what each solver cannot
        be combined with."""
        if self.hessian not in HESSIANS:
            raise OptionError("hessian", f"must be one of {', '.join(HESSIANS)}, "
                              f"got {self.hessian!r}")
        if self.solver == "fatrop" and self.hessian == "gauss-newton":
            raise OptionError("hessian", "gauss-newton is not available with solver=fatrop "
                              "(it takes the Lagrangian's Hessian)")
        if self.solver == "rti" and self.hessian == "exact":
            raise OptionError("hessian", "solver=rti takes the Gauss-Newton Hessian "
                              "(auto or gauss-newton), not exact")
        if self.solver == "rti" and self.cost_to_go == "gpi":
            raise OptionError("solver", "rti is not available with cost_to_go=gpi (its "
                              "terminal value's curvature is not kept convex)")
        if self.solver == "rti" and not self.warm_start:
            raise OptionError("solver", "rti needs warm_start=true (it iterates from the "
                              "previous plan; cold, every step would be FATROP's)")
        if not 1 <= self.rti_iterations <= 50:
            raise OptionError("rti_iterations", f"must be in 1..50, got {self.rti_iterations}")
        if not (np.isfinite(self.rti_tol) and self.rti_tol > 0):
            raise OptionError("rti_tol", f"must be a finite number > 0, got {self.rti_tol}")
        if self.rti_full_near not in AUTO_ON_OFF:
            raise OptionError("rti_full_near", f"must be one of {', '.join(AUTO_ON_OFF)}, "
                              f"got {self.rti_full_near!r}")
        if not (np.isfinite(self.rti_near) and self.rti_near >= 0):
            raise OptionError("rti_near", f"must be a finite number >= 0 [m], "
                              f"got {self.rti_near}")
        if not (np.isfinite(self.rti_fallback) and self.rti_fallback >= 0):
            raise OptionError("rti_fallback", f"must be a finite number >= 0, "
                              f"got {self.rti_fallback}")

    def for_plant(self, model: Any = None, filtered: bool = False) -> CecOptions:
        """These options with ``margin = -1`` and ``rti_full_near = auto`` resolved for the
        plant whose prediction ``model`` CEC plans with (None: the report's plant):
        ``MARGIN_SWEPT`` where the model moves continuously (``model.swept``, MuJoCo) and no
        safety filter is around CEC (``filtered``), else ``MARGIN_STEPPED``; FATROP's full
        solve near obstacles on where the model moves continuously, else off."""
        moving = bool(getattr(model, "swept", False))
        near = self.rti_full_near
        resolved = replace(self, rti_full_near=("on" if moving else "off") if near == "auto"
                           else near)
        if self.margin >= 0:
            return resolved
        swept = moving and not filtered
        return replace(resolved, margin=MARGIN_SWEPT if swept else MARGIN_STEPPED)


def auto_solver(options: CecOptions) -> str:
    """The solver ``solver=auto`` stands for with these options: the real-time iteration
    where it applies (on a plant that moves continuously, MuJoCo, with FATROP's full solve
    on the steps near an obstacle or wall: ``rti_full_near``), FATROP where it does not;
    IPOPT with the Gauss-Newton Hessian.

    The real-time iteration (6 QPs a step at most) against FATROP's full solve, seeds 0-4,
    measured. Kinematic: the regression set 40.1 against 39.9 and the held-out set 33.8
    against 33.7, the default scenario (seeds 0-19) 44.79 against 44.79, with no more runs
    touching under any filter (the regression set: none against 1 under the sampled filter),
    at 0.44x the median step (0.65 against 1.46 ms, the safety bench). MuJoCo, the
    iteration alone: the regression set 48.1 against 46.8, the held-out set 64.9 against
    63.7, and under the sampled filter 5 runs of 150 touching against 1 (31 contact steps
    against 2; gen-11-012, a 0.5 s period where it stops at its QP limit in two steps of
    three, tracked 40 % worse under it). With FATROP's full solve on the steps whose last
    plan comes within the clearance (``rti_near`` 0): the regression set 47.5 (1 run
    touching), the held-out set 63.1 (18 runs of 150 against 19; on another machine 64.4
    against FATROP's 63.6 and the iteration alone's 66.5), and under the sampled filter 4
    runs of 300 touching against FATROP's 4 (seeds 0-9; 51.6 against 51.2), at about half
    FATROP's median step. Before it, FATROP was chosen over qrqp's SQP, whose
    QPs failed often near obstacles on the identified model, and over IPOPT (16.5 ms a step
    against FATROP's 3.8 compiled on MuJoCo, tracking 53.1 against 53.9); on the kinematic
    plant FATROP tracked the held-out set 19 % better than SQP (33.3 against 41.1, seeds
    0-1)."""
    if options.hessian == "gauss-newton":
        return "ipopt"  # the Lagrangian-free Hessian of a full solve: IPOPT's option
    if options.hessian == "exact" or options.cost_to_go == "gpi" or not options.warm_start:
        return "fatrop"  # what the iteration cannot take (see CecOptions._check_solver)
    return "rti"
