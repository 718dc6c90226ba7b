"""Receding-horizon certainty-equivalent control (CEC): the report's discounted horizon-T
problem, built once as a parametric CasADi NLP and warm-started at every step.

At step k the controller solves, for the measured error e (heading wrapped) and the
reference window r_k..r_{k+T} (headings unwrapped along it)::

    min  Σ_{t=0}^{T-1} γ^t ℓ(e_t, u_t) + q_T(e_T) + ρ·Σ_t s_t
    s.t. e_0 = e,  e_{t+1} = g(t, e_t, u_t, 0),  u_t ∈ U,
         ‖p_t - c_i‖ ≥ r_i + pad_t - s_t     for every obstacle i,
         p_t inside the walls by pad_t, give or take s_t,     s_t ≥ 0,

where p_t = p̃_t + r_t, pad_t the footprint, margin and chance tightening of stage t
(:class:`tracking.controllers.clearance.ClearancePolicy`, where each obstacle distance is
defined), ℓ and q_T are the stage and terminal costs of
:mod:`tracking.problem.dynamics` and g its error dynamics (no second copy here). The position
constraints apply at t = 1..T-1 as in the report's code (t = 0 is the measured
position; ``constrain_final`` adds t = T, and T = 1 constrains t = 1). The slacks with
the exact (L1) penalty ρ leave the solution unchanged whenever the hard problem is
feasible (any ρ above the constraints' multipliers does), and keep it feasible when noise
pushes the robot inside the margin. The command applied over the last period, u_{-1}
(a parameter of the NLP for a model with an actuator response), is the run loop's
``u_prev`` (:meth:`tracking.controllers.base.Controller.applied`): the safety filter's
command when it intervened, not the one CEC proposed.

Solvers (``solver``): ``auto`` (default) is ``rti`` on both plants, on MuJoCo with
FATROP's full solve on the steps near an obstacle or wall (``rti_full_near``;
:func:`.options.auto_solver`; ``fatrop`` with an exact Hessian, ``cost_to_go=gpi`` or no
warm start, ``ipopt`` with a Gauss-Newton Hessian): on the kinematic plant the iteration
tracked as FATROP's full solve over the sets, with no more runs touching; on MuJoCo it
tracked 1.9-2.6 % worse alone, within about 1 % with FATROP near obstacles, at about half
FATROP's step. ``hessian``: exact (``auto`` for the full solves), or
``gauss-newton`` (the cost's own curvature: cheaper per iteration on the RK4 model, less
robust; not with FATROP). ``sqp`` — CasADi ``sqpmethod`` with the ``qrqp`` active-set QP
solver, exact Hessian convexified by eigenvalue clipping; ``fatrop`` — the same NLP in its
stage order (:mod:`.stagewise`) solved by FATROP; ``ipopt`` — the report's solver on the
same NLP; ``rti`` — a real-time iteration (:mod:`.rti`): a few Gauss-Newton QPs a step on
the NLP with the errors rolled out from the controls, one compiled function per QP with DAQP
inside, FATROP's full solve where a QP fails. All start from the previous solution shifted
by one step. Every call checks the solver's status. An iterate that stopped early (iteration
limit, tiny step) but satisfies every constraint to ``feasibility_tol`` is used and counted
as inexact; anything else fails, and the step is retried: from a cold start, then
(``rescue``) with IPOPT from a cold start, which also makes the very first step. If all
fail, the controller applies its previous plan shifted by one step (a stop when it has
none), counts it in ``solver_failures``, and never returns a NaN or an out-of-range control.

The package, in the order a step uses it: :mod:`.options` (``CecOptions``), :mod:`.problem`
(the NLP builder, ``CecProblem``), :mod:`.solvers` (the solvers, built and compiled:
``CecSolvers``), :mod:`.solve` (the solve policy: which solver a step, warm start,
retries, rescue, fallback), :mod:`.recovery` (the escape, the veto and the
stop-and-turn) and :mod:`.controller` (``CecController``); :mod:`.guidance` (the geodesic
cost-to-go, the default ``cost_to_go``) and :mod:`.cost_to_go` (GPI's value as the terminal
cost, an option); :mod:`.stagewise` orders the NLP stage by stage for FATROP; :mod:`.rti` is
the real-time iteration; :mod:`.compiled` writes the NLP's functions as C, compiles and
caches them on disk (``codegen=auto``, the default, compiles FATROP's and the real-time
iteration's: ~30 s once per new problem shape on MuJoCo, ~2 s on the Euler step).
"""

from tracking.controllers.cec.controller import CecController
from tracking.controllers.cec.options import HESSIANS, MAX_HORIZON, SOLVERS, CecOptions
from tracking.controllers.cec.problem import CecProblem
from tracking.controllers.cec.solve import SolvePolicy
from tracking.controllers.cec.solvers import CecSolvers, build_solvers

__all__ = ["HESSIANS", "MAX_HORIZON", "SOLVERS", "CecController", "CecOptions", "CecProblem",
           "CecSolvers", "SolvePolicy", "build_solvers"]
