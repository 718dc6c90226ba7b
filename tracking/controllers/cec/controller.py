"""The CEC controller: one step is the NLP solved by the solve policy, then the recovery
heuristics, then the command (see :mod:`tracking.controllers.cec` for the whole)."""

from __future__ import annotations

from typing import Any

import numpy as np

from tracking.controllers.base import Controller
from tracking.controllers.cec.guidance import geodesic_for
from tracking.controllers.cec.options import CecOptions
from tracking.controllers.cec.recovery import Recovery
from tracking.controllers.cec.solve import SolvePolicy
from tracking.controllers.cec.solvers import build_solvers
from tracking.plants.prediction import PlantModel
from tracking.problem.dynamics import error_state, wrap_angle
from tracking.problem.scenario import Scenario


class CecController(Controller):
    """Receding-horizon CEC; see :mod:`tracking.controllers.cec` for the problem and the
    solvers. ``problem`` is the NLP (:class:`CecProblem`), ``solving`` the run's solve
    policy (:class:`SolvePolicy`: warm start, counts), ``recovery`` its heuristics
    (:class:`Recovery`). The previous command is the loop's ``u_prev``."""

    name = "cec"
    avoids_obstacles = True
    Options = CecOptions

    def __init__(self, options: CecOptions | None = None):
        super().__init__(options)
        self.given_options = self.options  # as given; ``options``: resolved by plant at reset

    def reset(self, scenario: Scenario, model: PlantModel | None = None) -> None:
        super().reset(scenario, model)
        self.options = self.given_options.for_plant(self.model, self.filtered)
        self.solvers = build_solvers(scenario, self.options, self.model)
        self.problem = self.solvers.problem
        if self.options.rescue:  # built here, not inside the first step that needs it
            _ = self.solvers.rescue_solver
        T = self.options.horizon
        # The reference over the whole run and a horizon beyond, headings unwrapped once;
        # a window is a slice of it moved to the branch of its first (wrapped) heading.
        self._refs = scenario.reference.sample(np.arange(scenario.steps + T + 1))
        self._refs[:, 2] = np.unwrap(self._refs[:, 2])
        self.solving = SolvePolicy(self.solvers, scenario, self.model)
        self.recovery = Recovery(self.solving)
        self._plan: np.ndarray | None = None
        # The shortest paths keep the footprint (and the model's path-to-chord distance):
        # with the margin too they closed the corridors the capped pads open (measured).
        # The sides of a passage the pads keep closed (too little room for the noise) are
        # grown to close it to them too: through one, the plans followed them, paying the
        # pads' slack (generated MuJoCo corridors: 11 of 40 runs touching, measured).
        policy, bulge = self.problem.policy, self.problem.chord_pad
        self.geodesic = (geodesic_for(scenario, policy.radius + bulge,
                                      self.options.guidance_resolution,
                                      policy.closing_growth(scenario.arena, bulge))
                         if self.options.cost_to_go == "geodesic" else None)
        self.guided_steps = 0  # steps whose cost had a virtual target (a blocked view)
        self._slot_ids = list(range(self.problem.K))  # the obstacles in the NLP's slots
        # the passages that can cap a stage's pad (the NLP's "pads")
        self._passage_list = self.problem.policy.passages(
            scenario.arena, self.problem.chord_pad,
            max(self.problem.policy.stage_pad(t) for t in self.problem.stages))
        self.unslotted_steps = 0  # steps with an obstacle in reach left out of the slots
        # An obstacle this close to the robot can be met within one step at full speed.
        robot = scenario.robot
        self._reach = (robot.v_range[1] * scenario.dt + self.problem.chord_pad
                       + max(self.problem.policy.stage_pad(t) for t in range(1, T + 1)))

    def window(self, k: int) -> np.ndarray:
        """Reference poses r_k..r_{k+T} (T+1, 3), the first heading wrapped, the rest
        unwrapped from it (equal to ``reference.window(k, T+1)``)."""
        T = self.options.horizon
        if k + T + 1 > len(self._refs):
            return self.scenario.reference.window(k, T + 1)
        ref = self._refs[k:k + T + 1].copy()
        ref[:, 2] -= ref[0, 2] - wrap_angle(ref[0, 2])
        return ref

    def act(self, k: int, state: np.ndarray) -> np.ndarray:
        ref = self.window(k)
        e0 = error_state(state, ref[0])
        if not np.all(np.isfinite(e0)):
            return self._fallback(ref, None)
        u_prev = self.u_prev
        gaps, wall_gaps = self._passages(state, ref)
        p = self.problem.parameters(e0, ref, u_prev, self._offsets(state, ref),
                                    self._value_model(k, state, ref, e0, u_prev),
                                    self._slots(state, gaps), wall_gaps)
        result = self.solving.solve(e0, ref, p, u_prev)
        if result is None:
            return self._fallback(ref, e0[2])
        rec = self.recovery
        result = rec.unpark(result, e0, ref, state, p, u_prev)
        result, hits = rec.veto(result, e0, ref, state, p, u_prev)
        self.solving.keep(result, ref)
        w = result[0]
        self._plan = self.problem.positions(w, ref, e0)
        u = rec.stop_and_turn(state, w[:2], u_prev) if hits else w[:2]
        return self._command(u)

    def _offsets(self, state: np.ndarray, ref: np.ndarray) -> np.ndarray | None:
        """The cost's target offsets d_1..d_T: from the previous plan shifted by one step
        (the current position before there is one) to the window's r_1..r_T."""
        if self.geodesic is None:
            return None
        T = self.options.horizon
        if self._plan is not None:
            plan = self._plan[np.minimum(np.arange(2, T + 2), T)]
        else:
            plan = np.tile(state[:2], (T, 1))
        d = self.geodesic.offsets(plan, ref[1:, :2], self.options.guidance_detour,
                                  self.options.guidance_angle)
        self.guided_steps += bool(np.any(d))
        return d

    def _passages(self, state: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The narrowest passage of each obstacle and wall among those the robot, the
        reference window or the last plan is in (within the gap's half-width and the margin
        of its midpoint): their pads are capped only there, not all round. Within a
        full-speed step and the pads instead, the default scenario's C2 (0.5 m from a wall)
        lost its margin in MuJoCo and touched (measured). Without the plan, a robot at a
        passage's mouth kept the uncapped pads while its plan pressed into the passage, and
        waited there (MuJoCo regression set, seeds 0-4: 53.0 against 50.5 with it)."""
        near = np.vstack([state[:2], ref[:, :2]] +
                         ([] if self._plan is None else [self._plan[1:]]))
        return self.problem.policy.passage_gaps(self.scenario.arena, self.problem.chord_pad,
                                                near, self.options.margin, self._passage_list)

    def _slots(self, state: np.ndarray, gaps: np.ndarray) -> np.ndarray | None:
        """The NLP's obstacle slots for this step: the ``max_obstacles`` nearest the robot
        (None: all of them fit). An obstacle that stays among them keeps its slot, so the
        warm start's multipliers stay with their constraint."""
        pb = self.problem
        n = len(self.scenario.arena.obstacles)
        if pb.K == n:
            return pb.slot_values(np.arange(n), gaps)
        # Nearest the robot: measured against the path planned last step instead, the slots
        # changed more often and MuJoCo clutter tracked worse (149 against 109, measured).
        clear = self.scenario.arena.clearances(state[:2])[:n]
        nearest = set(np.argpartition(clear, pb.K - 1)[:pb.K].tolist())
        incoming = iter(sorted(nearest - set(self._slot_ids), key=lambda i: clear[i]))
        self._slot_ids = [i if i in nearest else next(incoming) for i in self._slot_ids]
        left_out = np.ones(n, bool)
        left_out[self._slot_ids] = False
        self.unslotted_steps += bool(np.any(clear[left_out] < self._reach))  # in reach
        return pb.slot_values(np.array(self._slot_ids), gaps)

    def _value_model(self, k: int, state, ref, e0, u_prev) -> np.ndarray | None:
        """The terminal value's quadratic model (cost_to_go = gpi) around the terminal error
        of the warm start (the robot standing still before there is one)."""
        value = self.problem.value
        if value is None:
            return None
        T = self.options.horizon
        if self.solving.w is not None:
            w0 = self.solving.shifted(ref, e0[2], u_prev)[0]
            e_bar = self.problem.split(w0)[1][-1]
        else:
            e_bar = error_state(state, ref[T])
        return value.model(k + T, e_bar)

    def _command(self, u: np.ndarray) -> np.ndarray:
        """The command returned, clipped to the box (a copy)."""
        return np.clip(u, self.scenario.robot.u_min, self.scenario.robot.u_max)

    def _fallback(self, ref: np.ndarray, e0_heading: float | None) -> np.ndarray:
        """A failed call: the previous plan shifted by one step, or a stop without one."""
        self.solver_failures += 1
        u, self._plan = self.solving.fallback(ref, e0_heading, self.u_prev)
        return self._command(u)

    def plan(self) -> np.ndarray | None:
        """Predicted positions p_0..p_T (T+1, 2) of the last solve, or of the previous plan
        shifted by one step after a failure; None before any plan exists."""
        return self._plan

    def info(self) -> dict[str, Any]:
        return {"solver": self.solvers.solver_name, "hessian": self.solvers.hessian,
                "compiled": self.solvers.compiled,
                "horizon": self.options.horizon,
                "margin": self.options.margin, "model": self.model.describe(),
                "path_points": self.problem.path_points,
                "cost_to_go": self.options.cost_to_go, "guided_steps": self.guided_steps,
                "obstacle_slots": self.problem.K, "unslotted_steps": self.unslotted_steps,
                **self.solving.info(), **self.recovery.info()}
