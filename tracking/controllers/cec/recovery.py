"""CEC's recovery heuristics, applied to a step's solution: the escape from a standstill
inside the margin (turn-then-drive guesses), the veto of a first step that runs into an
obstacle or wall, and the stop-and-turn that replaces a vetoed step nothing better
replaces. Their counts: ``escapes``, ``vetoes``, ``stops``."""

from __future__ import annotations

import numpy as np

from tracking.controllers.cec.solve import Result, SolvePolicy
from tracking.problem.dynamics import wrap_angle

ESCAPE_SPEED = 0.02  # [m/s]: a first move no faster than this stands still
ESCAPE_AFTER = 2  # steps parked inside the margin before the escape guesses are tried
# Headings into the arena, normal to each wall, in ArenaConfig.clearances' order.
WALL_NORMALS = (0.0, np.pi, np.pi / 2, -np.pi / 2)  # xmin, xmax, ymin, ymax


class Recovery:
    """The heuristics of one run, on the solve policy ``solving``."""

    def __init__(self, solving: SolvePolicy):
        self.solving = solving
        self.problem, self.scenario = solving.problem, solving.scenario
        self.model, self.options = solving.model, solving.options
        self.policy = self.problem.policy
        self.escapes = 0
        self.vetoes = 0  # solutions whose first step collides, solved again
        self.stops = 0  # ... and still colliding: stopped (turning as planned) instead
        self.parked_for = 0  # consecutive steps parked inside the margin
        self.parked_pad = self.policy.parked_pad(self.problem.stages)

    # ------------------------------------------------------------------ escape
    def unpark(self, result: Result, e0, ref, state, p, u_prev) -> Result:
        """``result``, or after ESCAPE_AFTER parked steps the best escape (:meth:`escape`)."""
        parked = self.options.escape and self.parked(result[0], state)
        self.parked_for = self.parked_for + 1 if parked else 0
        if self.parked_for >= ESCAPE_AFTER:
            return self.escape(result, e0, ref, state, p, u_prev)
        return result

    def parked(self, w: np.ndarray, state: np.ndarray) -> bool:
        """True when the plan's first move stands still (v below ESCAPE_SPEED) with the robot
        inside the escape band (:meth:`ClearancePolicy.parked_pad`): the standstill that
        noise walks into an obstacle, a local minimum of the NLP (at v = 0 turning away
        moves nothing, so no gradient says to)."""
        U = self.problem.split(w)[0]
        if U[0, 0] > ESCAPE_SPEED:
            return False
        return bool(self.scenario.arena.clearance(state[:2], self.parked_pad) < 0.0)

    def escape_guesses(self, state: np.ndarray) -> list[np.ndarray]:
        """Controls that turn in place for as many steps as the turn needs, then drive at
        full speed: away from the nearest obstacle or wall (turning either way), and along
        it (either tangent, turning the shorter way), which keeps nearer a reference that
        runs past or through it."""
        sc, T = self.scenario, self.problem.T
        clear = sc.arena.clearances(state[:2], sc.robot.radius)
        i = int(np.argmin(clear))
        obstacles = sc.arena.obstacles
        if i < len(obstacles):  # away from the nearest obstacle's centre
            cx, cy, _ = obstacles[i]
            away = np.arctan2(state[1] - cy, state[0] - cx)
        else:  # the nearest wall: into the arena, normal to it
            away = WALL_NORMALS[i - len(obstacles)]
        v_max, w_lo, w_hi = sc.robot.v_range[1], sc.robot.w_range[0], sc.robot.w_range[1]
        guesses = []
        turns = [(away, w_hi), (away, w_lo)]
        for side in (np.pi / 2, -np.pi / 2):
            target = away + side
            turns.append((target, w_hi if wrap_angle(target - state[2]) > 0 else w_lo))
        for target, w in turns:
            turn = wrap_angle(target - state[2])
            need = turn if w > 0 else -turn
            need = need % (2 * np.pi)
            n = int(np.clip(np.ceil(need / (abs(w) * sc.dt) - 1e-9), 0, T - 1))
            U = np.tile([0.0, 0.0], (T, 1))
            U[:n] = [max(sc.robot.v_range[0], 0.0), w]
            U[n:] = [v_max, 0.0]
            guesses.append(np.clip(U, sc.robot.u_min, sc.robot.u_max))
        return guesses

    def escape(self, result: Result, e0, ref, state, p, u_prev) -> Result:
        """Solve again from escape guesses (:meth:`escape_guesses`); keep the solution of
        least cost (the parked one included). Outside the margin proper (in the escape
        band) the guesses are compared as they are, without solving: a solve from each
        cost up to 40 ms a step there, mostly for nothing (noise off on the default
        scenario: p99 4.8 -> 40 ms, no escape taken)."""
        pb, solving = self.problem, self.solving
        best, best_f = result, pb.objective(result[0], p)
        inside = self.scenario.arena.clearance(state[:2], self.policy.margin_pad) < 0.0
        # From each guess the step's own solver: the real-time iteration's few QPs where
        # it is the solver, else a full solve from a cold start.
        cold = solving.solvers.rti is None
        for U in self.escape_guesses(state):
            w0 = solving.guess(e0, ref, p, u_prev, U)
            cand = solving.attempt(w0, *solving.zeros(), p=p, cold=cold) if inside else None
            # A guess is a feasible plan of the NLP itself (the model's rollout, slacks
            # that satisfy every constraint): when the solver stops short from it (seen:
            # the iteration limit on every escape of a parked MuJoCo run), it is kept.
            for w, lam_x, lam_g in ([cand] if cand is not None else []) + \
                    [(w0, *solving.zeros())]:
                f = pb.objective(w, p)
                if f < best_f - 1e-9:
                    best, best_f = (w, lam_x, lam_g), f
        self.escapes += int(best is not result)
        return best

    # ------------------------------------------------------------------ veto
    def hits_next(self, state: np.ndarray, u: np.ndarray, u_prev: np.ndarray) -> bool:
        """True when the model's step from ``state`` under ``u`` after ``u_prev`` (its end,
        and on a plant that moves continuously the path's midpoint) ends inside an
        obstacle or a wall while the robot is clear of them now."""
        sc = self.scenario
        poses = self.model.path_array(state, u, u_prev, sc.dt, 2 if self.model.swept else 1)
        # one clearance call: now, then the step's poses
        clear = sc.arena.clearance(np.vstack([state[:2], poses[:, :2]]), sc.robot.radius)
        if clear[0] < 0.0:
            return False  # already in contact: the plan's job is to get out
        return bool(clear[1:].min() < 0.0)

    def veto(self, result: Result, e0, ref, state, p, u_prev) -> tuple[Result, bool]:
        """``result``, or, when its first step runs into an obstacle or a wall, IPOPT's
        from a cold start if that one does not; and whether the kept one still does."""
        hits = self.options.veto and self.hits_next(state, result[0][:2], u_prev)
        if hits and self.options.rescue:
            # Seen: an early stop with a large first-stage slack accepted as feasible, the
            # robot driven 0.12 m into an obstacle. IPOPT from a cold start, once.
            self.vetoes += 1
            again = self.solving.cold_rescue(e0, ref, p, u_prev)
            if again is not None and not self.hits_next(state, again[0][:2], u_prev):
                return again, False
        return result, bool(hits)

    def stop_and_turn(self, state: np.ndarray, u: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """For a vetoed ``u``: a stop turning as planned, unless that runs in too."""
        sc = self.scenario
        stop = np.clip([0.0, u[1]], sc.robot.u_min, sc.robot.u_max)
        if not self.hits_next(state, stop, u_prev):
            self.stops += 1
            return stop
        return u

    def info(self) -> dict:
        return {"escapes": self.escapes, "vetoes": self.vetoes, "stops": self.stops}
