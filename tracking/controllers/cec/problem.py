"""CEC's NLP builder: the parametric problem of one (scenario, options, plant model), its
variables, dynamics, position constraints with the chance tightening, cost and bounds, as
CasADi expressions and functions. No solver here (:mod:`tracking.controllers.cec.solvers`)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from tracking.controllers.cec.cost_to_go import ValueTable
from tracking.controllers.cec.options import CecOptions
from tracking.controllers.clearance import ClearancePolicy
from tracking.plants.prediction import PlantModel
from tracking.problem.dynamics import stage_cost, terminal_cost
from tracking.problem.scenario import Scenario

FAR = 1e6  # [m] a passage gap standing for "none" (inf) in the NLP's parameters


class CecProblem:
    """The parametric NLP of one (scenario, options) pair, built once.

    Decision vector ``w = [u_0..u_{T-1}, e_1..e_T, s]`` (controls, predicted errors, one
    slack per constrained stage); parameter ``p = [e_0, r_0..r_T, u_{-1}, d_1..d_T]`` (the
    measured error, the reference window, one pose per row, the command applied over the
    last period, which a plant with an actuator response remembers, and the cost's target
    offsets: stage t's position cost is measured from r_t − d_t, the global cost-to-go's
    virtual target, :mod:`tracking.controllers.cec.guidance`; d = 0 is the report's cost).

    The dynamics are the plant's prediction model ``model`` (:mod:`tracking.plants.prediction`):
    e_{t+1} = F(e_t + r_t, u_t, u_{t-1}) − r_{t+1}. Stage t keeps ``policy.stage_pads(t)``
    (footprint, margin and chance tightening, capped where a passage the robot fits
    through would close, :class:`ClearancePolicy`) from every obstacle
    and wall. With ``path_points`` > 0 the swept path of each step up to the last
    constrained stage is covered too, with ``chord_pad`` (the model's largest path-to-chord
    distance) added: obstacles at ``path_points`` points of the step's chord, walls at the
    stages (the chord's ends; a half-plane keeps the chord inside when it keeps its ends, so
    the path stays inside when the ends keep ``chord_pad`` more)."""

    def __init__(self, scenario: Scenario, options: CecOptions, model: PlantModel,
                 value: ValueTable | None = None):
        options = options.for_plant(model)  # -1: unfiltered; CecController's come resolved
        self.T = T = options.horizon
        self.options, self.model, self.value = options, model, value
        self.scenario = scenario
        self.obstacles = scenario.arena.obstacles
        self.policy = ClearancePolicy.from_options(scenario, cec=options)
        last = T if options.constrain_final or T == 1 else T - 1
        self.stages = list(range(1, last + 1))
        S = len(self.stages)
        self.nu, self.ne, self.ns = 2 * T, 3 * T, S
        self.nb = S  # the tightening band's slacks, one per constrained stage
        self.nw = self.nu + self.ne + self.ns + self.nb

        U, E = ca.SX.sym("u", 2, T), ca.SX.sym("e", 3, T)
        s, band = ca.SX.sym("s", S), ca.SX.sym("b", S)
        e0 = ca.SX.sym("e0", 3)
        ref = ca.SX.sym("ref", 3, T + 1)
        u_prev = ca.SX.sym("u_prev", 2)
        offsets = ca.SX.sym("d", 2, T)
        self._value = ca.SX.sym("value", ValueTable.N_PARAMS)
        # Obstacle slots: centre, radius and narrowest passage of the K obstacles nearest
        # the robot (all of them when there are at most cec.max_obstacles), parameters.
        n_obs = len(scenario.arena.obstacles)
        self.K = K = min(n_obs, options.max_obstacles)
        self._slots = ca.SX.sym("obstacles", 4, K)
        self._wall_gaps = ca.SX.sym("wall_gaps", 4)  # each wall's narrowest passage
        self.w = ca.vertcat(ca.vec(U), ca.vec(E), s, band)
        n_path = options.path_points if options.path_points >= 0 else int(model.swept)
        self.path_points = n_path
        # The swept path of step t is kept clear through points of its chord, with the
        # model's largest path-to-chord distance added to their clearance (linear in the
        # decision variables: the exact path points stall qrqp, measured).
        self.chord_pad = model.chord_deviation(scenario.dt, scenario.robot.u_min,
                                               scenario.robot.u_max) if n_path else 0.0
        numbers = self._scenario_numbers(scenario)
        self.p = ca.vertcat(e0, ca.vec(ref), u_prev, ca.vec(offsets), self._value,
                            ca.vec(self._slots), self._wall_gaps, numbers)
        self.np = self.p.shape[0]
        # The parameters' symbols, for a second ordering of the same NLP (.stagewise).
        self.symbols = {"e0": e0, "ref": ref, "u_prev": u_prev, "offsets": offsets,
                        "dt": self._num["dt"]}
        errs = [e0] + [E[:, t] for t in range(T)]
        # The cost's errors: positions from the virtual targets r_t - d_t.
        cost_errs = [e0] + [ca.vertcat(E[:2, t] + offsets[:, t], E[2, t]) for t in range(T)]

        self.f = self._cost(scenario, cost_errs, U, s, band)
        self.gaps, self.wall_gaps = self.policy.passage_gaps(scenario.arena, self.chord_pad)
        dyn, inside = self._dynamics(scenario, errs, E, U, ref, u_prev, n_path)
        cons = self._positions(scenario, errs, ref, inside, s + band)
        self.n_dyn = 3 * T
        self.n_per_stage = 4 + (1 + n_path) * K
        self.g = g = ca.vertcat(*dyn, *cons)
        self.ng = g.shape[0]
        self._bounds(scenario)
        self.nlp = {"x": self.w, "p": self.p, "f": self.f, "g": g}
        fixed = self.fixed(self.nlp)
        self._objective = ca.Function("cec_f", [self.w, self.p], [fixed["f"]])
        self._constraints = ca.Function("cec_g", [self.w, self.p], [fixed["g"]])

    def _scenario_numbers(self, scenario: Scenario) -> ca.SX:
        """The scenario's numbers in the NLP as parameters (``_num``: their symbols,
        ``number_values``: their values), so that the expression, and so its compiled
        library (:mod:`.compiled`), is one for every scenario of the same shape: dt, Q, R,
        q, the discounts γ^t, the walls, each constrained stage's pad, the footprint and
        the swept path's chord bulge."""
        c, T = scenario.cost, self.T
        values = {"dt": [scenario.dt], "Q": np.asarray(c.Q_matrix, float).ravel(),
                  "R": np.asarray(c.R_matrix, float).ravel(), "q": [c.q],
                  "discount": [c.gamma ** t for t in range(T + 1)],
                  "bounds": list(scenario.arena.bounds),
                  "pads": [self.policy.stage_pad(t) for t in self.stages],
                  "radius": [self.policy.radius], "bulge": [self.chord_pad]}
        self._num, parts = {}, []
        for name, v in values.items():
            sym = ca.SX.sym(name, len(v))
            self._num[name] = sym.reshape((2, 2)).T if name in ("Q", "R") else sym
            parts.append(sym)
        self.number_values = np.concatenate([np.asarray(v, float) for v in values.values()])
        self._numbers = ca.vertcat(*parts)
        return self._numbers

    def fixed(self, nlp: dict) -> dict:
        """``nlp`` (this problem's, or its stage order's) with the scenario's numbers put
        in as constants, which CasADi folds: the interpreted functions run ~7 % faster
        than with them as parameters (kinematic plant, measured); the parameter vector
        keeps its layout."""
        sym, val = self._numbers, ca.DM(self.number_values)
        f, g = ca.substitute([nlp["f"], nlp["g"]], [sym], [val])
        return {**nlp, "f": f, "g": g}

    def _cost(self, scenario: Scenario, errs: list, U: ca.SX, s: ca.SX,
              band: ca.SX) -> ca.SX:
        """Σ γ^t ℓ(e_t, u_t) + q_T(e_T) + ρ·Σ s (the shared stage and terminal costs);
        with GPI's value table, γ^T·V_{k+T}(e_T) in place of q_T."""
        c, T, num = scenario.cost, self.T, self._num
        Q, R, q, discount = num["Q"], num["R"], num["q"], num["discount"]
        if self.value is not None:
            f = discount[T] * ValueTable.cost(self._value, errs[T])
        else:
            f = terminal_cost(errs[T], Q, q, c.heading)
        for t in range(T):
            f += discount[t] * stage_cost(errs[t], U[:, t], Q, q, R, c.heading)
        if self.ns:
            f += self.options.slack_penalty * ca.sum1(s)
            f += self.options.chance_penalty * ca.sum1(band)
        return f

    def _dynamics(self, scenario: Scenario, errs: list, E: ca.SX, U: ca.SX, ref: ca.SX,
                  u_prev: ca.SX, n_path: int) -> tuple[list, list]:
        """The model's step as equality constraints, and the ``n_path`` chord points of
        each step (absolute positions) for the swept-path constraints."""
        prev = [u_prev] + [U[:, t] for t in range(self.T - 1)]
        dyn, inside = [], []
        for t in range(self.T):
            pose = errs[t] + ref[:, t]
            dyn.append(E[:, t] - (self.model.step(pose, U[:, t], prev[t], self._num["dt"])
                                  - ref[:, t + 1]))
            nxt = E[:, t] + ref[:, t + 1]
            inside.append([pose + (i / (n_path + 1)) * (nxt - pose)
                           for i in range(1, n_path + 1)])
        return dyn, inside

    def _positions(self, scenario: Scenario, errs: list, ref: ca.SX, inside: list,
                   s: ca.SX) -> list:
        """Per constrained stage (``n_per_stage`` rows, each >= 0): the four walls, every
        obstacle slot, then every slot at each chord point of the step ending there. A
        slot's (and a wall's) pad is :meth:`ClearancePolicy.passage_pad` of the stage's pad
        and its narrowest passage near the robot (parameters, as the slot's obstacle is)."""
        num = self._num
        xmin, xmax, ymin, ymax = (num["bounds"][i] for i in range(4))
        slots = self._slots
        bulge = num["bulge"]
        cons = []
        def padded(pad: ca.SX, gap: ca.SX) -> ca.SX:
            return self.policy.passage_pad(pad, gap, bulge, num["radius"])

        for i, t in enumerate(self.stages):
            pad = num["pads"][i]
            # the path bulges up to chord_pad past the chord
            wall = [padded(pad, self._wall_gaps[w]) + bulge for w in range(4)]
            x, y = errs[t][0] + ref[0, t], errs[t][1] + ref[1, t]
            cons += [x - (xmin + wall[0]) + s[i], (xmax - wall[1]) - x + s[i],
                     y - (ymin + wall[2]) + s[i], (ymax - wall[3]) - y + s[i]]
            keep = []  # each slot's clearance from the centre: radius + pad
            for j in range(self.K):
                cx, cy, r, gap = slots[0, j], slots[1, j], slots[2, j], slots[3, j]
                keep.append((cx, cy, r + padded(pad, gap)))
            cons += [ca.sqrt((x - cx) ** 2 + (y - cy) ** 2) - k + s[i] for cx, cy, k in keep]
            for q in inside[t - 1]:  # the swept path of the step that ends at stage t
                cons += [ca.sqrt((q[0] - cx) ** 2 + (q[1] - cy) ** 2)
                         - (k + bulge) + s[i] for cx, cy, k in keep]
        return cons

    def slot_values(self, ids: np.ndarray, gaps: np.ndarray | None = None) -> np.ndarray:
        """The slots' parameters (4, K) for the obstacles ``ids`` (K indices into the
        scenario's obstacles), with their passage ``gaps`` (all obstacles'; None: every
        passage of the arena, :meth:`ClearancePolicy.passage_gaps`)."""
        gaps = self.gaps if gaps is None else gaps
        obs = np.asarray(self.obstacles, float).reshape(-1, 3)[ids]
        return np.column_stack([obs, np.minimum(gaps[ids], FAR)]).T

    def _bounds(self, scenario: Scenario) -> None:
        """g: dynamics = 0, inequalities >= 0; w: the control box, slacks >= 0."""
        T, S, robot = self.T, self.ns, scenario.robot
        n_ineq = self.ng - self.n_dyn
        self.lbg = np.zeros(self.ng)
        self.ubg = np.concatenate([np.zeros(self.n_dyn), np.full(n_ineq, np.inf)])
        self.band_max = np.array([self.policy.tightening(t) for t in self.stages])
        self.lbx = np.concatenate([np.tile(robot.u_min, T), np.full(3 * T, -np.inf),
                                   np.zeros(2 * S)])
        self.ubx = np.concatenate([np.tile(robot.u_max, T), np.full(3 * T + S, np.inf),
                                   self.band_max])

    def tightening(self, t: int) -> float:
        """The chance tightening at stage t [m] (:meth:`ClearancePolicy.tightening`)."""
        return self.policy.tightening(t)

    def parameters(self, e0: np.ndarray, ref: np.ndarray, u_prev: np.ndarray,
                   offsets: np.ndarray | None = None, value: np.ndarray | None = None,
                   slots: np.ndarray | None = None,
                   wall_gaps: np.ndarray | None = None) -> np.ndarray:
        """The parameter vector ``p`` of the measured error, the window (T+1, 3), the last
        command, the target offsets d_1..d_T (T, 2; zero when None), the terminal value's
        model (:meth:`ValueTable.model`; zero when None), the obstacle slots
        (:meth:`slot_values`; the first K obstacles when None) and the walls' passage gaps
        (every passage of the arena when None)."""
        d = np.zeros(2 * self.T) if offsets is None else np.asarray(offsets, float).ravel()
        v = np.zeros(ValueTable.N_PARAMS) if value is None else value
        if slots is None:
            slots = self.slot_values(np.arange(self.K))
        walls = np.minimum(self.wall_gaps if wall_gaps is None else wall_gaps, FAR)
        return np.concatenate([e0, ref.ravel(), u_prev, d, v, slots.T.ravel(), walls,
                               self.number_values])

    def objective(self, w: np.ndarray, p: np.ndarray) -> float:
        """The NLP's cost at ``w`` for parameters ``p``."""
        return float(self._objective(w, p))

    def constraints(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """g(w) for parameters ``p``: the dynamics rows, then ``n_per_stage`` per stage."""
        return self._constraints(w, p).full().ravel()

    def with_feasible_slacks(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``w`` with each stage's slack the least that satisfies all of that stage's
        inequality constraints (the stages, walls and swept-path points)."""
        w = w.copy()
        if not self.ns:
            return w
        i = self.nu + self.ne
        w[i:i + self.ns] = 0.0
        w[i + self.ns:] = self.band_max  # the band in use: the hard slack's least
        g = self.constraints(w, p)[self.n_dyn:].reshape(-1, self.n_per_stage)
        w[i:i + self.ns] = np.maximum(0.0, -g.min(axis=1))
        return w

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Controls (T, 2), predicted errors e_1..e_T (T, 3) and slacks of ``w`` (the
        band's are :meth:`band`)."""
        i = self.nu + self.ne
        return (w[:self.nu].reshape(self.T, 2), w[self.nu:i].reshape(self.T, 3),
                w[i:i + self.ns])

    def band(self, w: np.ndarray) -> np.ndarray:
        """The tightening band's slacks of ``w`` (one per constrained stage)."""
        return w[self.nu + self.ne + self.ns:]

    def positions(self, w: np.ndarray, ref: np.ndarray, e0: np.ndarray) -> np.ndarray:
        """Predicted positions p_0..p_T (T+1, 2) of ``w`` for the window ``ref``."""
        E = np.vstack([e0, self.split(w)[1]])
        return E[:, :2] + ref[:, :2]

    def violation(self, w: np.ndarray, g: np.ndarray) -> float:
        """The largest violation of any constraint or bound by ``w`` with values ``g``."""
        return float(max(np.max(self.lbg - g), np.max(g - self.ubg),
                         np.max(self.lbx - w), np.max(w - self.ubx), 0.0))
