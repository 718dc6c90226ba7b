"""The GPI controller: the stochastic problem solved offline, a cheap decision online.

Online (``gpi.online``):

* ``lookahead`` (default): a one-step look-ahead on the solved value function,
  ``u = argmin_u ℓ(e, u) + γ·E[V_{t+1}(e'(u) + w)]`` over a finer control grid
  (``lookahead_v`` × ``lookahead_w``) with the exact Gaussian expectation of the
  interpolated value (the same weights as the solver). It uses the measured error itself,
  not its nearest node, and controls between the solver's ones. The next error e'(u) is the
  plant's prediction model (``self.model``: the Euler step on the kinematic plant, the
  identified model with the previous command in MuJoCo).

The value function is solved offline on the report's Euler error dynamics: its exact
Gaussian transitions rely on the position shift depending on v alone and the heading
shift on ω alone (:mod:`tracking.controllers.gpi.problem`), which the arc and the actuator response
break, and the previous command is not part of its state. The one-step look-ahead is where
the plant's model enters.
* ``policy``: the stored greedy control of the nearest grid node, for comparison.

When the error is off the grid for every control (lost), it recovers with the obstacle-aware
law of :func:`tracking.controllers.safety.recovery_control` (a short look-ahead over a
control grid on the plant's model, scored by the distance to the reference and the swept path's
clearance) and
counts a recovery (``counters()["recoveries"]``), not a solver failure.

An episode may run past ``scenario.steps`` (a longer ``time_limit`` in the dm_control
suite): the reference is sampled on demand, and the time slice is ``k mod period`` for a
periodic reference, the last slice (then the terminal value) for a finite horizon.

The loaded or solved policy is kept between resets: a reset with the same scenario
(fingerprint) reuses it without touching the disk, so a controller built once per worker
costs one load, not one per run.
"""

from __future__ import annotations

import numpy as np

from tracking.controllers.base import Controller
from tracking.controllers.clearance import ClearancePolicy
from tracking.controllers.gpi import PolicyData, obtain_policy
from tracking.controllers.gpi.expect import compiled_expectation
from tracking.controllers.gpi.grid import (
    band_width,
    dense_from_periodic,
    hat_gauss_band,
    hat_gauss_periodic,
)
from tracking.controllers.gpi.options import GPIOptions
from tracking.controllers.safety import ClearanceCheck, SafetyOptions, recovery_control
from tracking.plants.prediction import EulerModel, PlantModel
from tracking.problem.dynamics import control_cost, error_state, error_step, wrap_angle
from tracking.problem.scenario import Scenario

PLAN_STEPS = 10  # steps of the predicted path plan() draws
REFINE = 24  # controls the look-ahead scores again with a plant model other than Euler
RECOVERY_STEPS = 3  # periods the off-grid recovery looks ahead


class GPIController(Controller):
    """Generalized policy iteration on the discretised (time, error) space; see
    :mod:`tracking.controllers.gpi` for the solver and :class:`GPIOptions` for the grid."""

    name = "gpi"
    avoids_obstacles = True
    Options = GPIOptions

    def __init__(self, options: GPIOptions | None = None):
        super().__init__(options)
        # (scenario fingerprint, options) -> the policy obtained for them, kept for reuse
        self._loaded: tuple[tuple[str, GPIOptions], tuple[PolicyData, GPIOptions, str]] | None
        self._loaded = None

    def reset(self, scenario: Scenario, model: PlantModel | None = None) -> None:
        super().reset(scenario, model)
        key = (scenario.fingerprint(), self.options)
        if self._loaded is None or self._loaded[0] != key:
            self._loaded = None  # a failed load below must not leave the old policy
            self._loaded = (key, obtain_policy(scenario, self.options))
        data, opts, source = self._loaded[1]
        self.data, self.effective, self.source = data, opts, source
        g = data.grid
        sigma = np.asarray(scenario.noise.sigma, dtype=float)
        self.sigma = sigma
        nb = opts.noise_band
        self.bands = (band_width(g.x, sigma[0], nb), band_width(g.y, sigma[1], nb),
                      band_width(g.theta, sigma[2], nb, periodic=True))
        self.refs = scenario.reference.sample(np.arange(scenario.steps + 1))
        vf = np.linspace(*scenario.robot.v_range, self.options.lookahead_v)
        wf = np.linspace(*scenario.robot.w_range, self.options.lookahead_w)
        self.U = np.stack(np.meshgrid(vf, wf, indexing="ij"), axis=-1)
        self.u_cost = control_cost(self.U, scenario.cost.R_matrix)
        self.grid_controls = np.stack(np.meshgrid(g.v, g.w, indexing="ij"), -1).reshape(-1, 2)
        self._last: tuple[int, np.ndarray, np.ndarray] | None = None
        self.recoveries = 0
        recovery = SafetyOptions(margin=ClearancePolicy.from_options(
            scenario, safety=SafetyOptions()).filter_margin(self.avoids_obstacles))
        self._recovery = ClearanceCheck(scenario, self.model, recovery)
        self._recovery_U = self._recovery.grid()
        self._expect = compiled_expectation(g, sigma, self.bands, nb)

    def _ref(self, k: int) -> np.ndarray:
        """The reference pose at step ``k``; the table grows (doubling) when an episode
        runs past ``scenario.steps``."""
        if k >= len(self.refs):
            n = max(2 * len(self.refs), k + 2)
            self.refs = self.scenario.reference.sample(np.arange(n))
        return self.refs[k]

    def _slice(self, k: int) -> int:
        T = self.data.grid.period
        return k % T if self.data.grid.periodic else min(k, T - 1)

    def _next(self, t: int) -> tuple[np.ndarray, float]:
        g, d = self.data.grid, self.data
        if t + 1 < g.period:
            return d.values[t + 1], float(d.far_value[t + 1])
        if g.periodic:
            return d.values[0], float(d.far_value[t + 1])
        return d.terminal_value, float(d.far_value[t + 1])

    def error(self, k: int, state: np.ndarray) -> np.ndarray:
        ref = self._ref(k)
        return error_state(state, ref)

    def act(self, k: int, state: np.ndarray) -> np.ndarray:
        self._last = (k, np.array(state, dtype=float), self.u_prev.copy())
        return self._decide(k, state)

    def _decide(self, k: int, state: np.ndarray) -> np.ndarray:
        e = self.error(k, state)
        t = self._slice(k)
        if self.options.online == "policy":
            return self._stored(t, e, k, state)
        return self._lookahead(t, e, k, state)

    def plan(self) -> np.ndarray | None:
        """What the policy expects if no noise came: positions (PLAN_STEPS + 1, 2) of the
        policy rolled forward on the noise-free model from the last measured state, for
        videos and plots. Computed on demand (about PLAN_STEPS look-ups); counts nothing."""
        if self._last is None:
            return None
        k, x, u_prev = self._last
        kept = self.solver_failures, self.recoveries, self.u_prev
        self.u_prev = u_prev
        points = [x[:2].copy()]
        for j in range(PLAN_STEPS):
            u = self._decide(k + j, x)
            x = self.model.step(x, u, self.u_prev, self.scenario.dt)
            self.u_prev = u  # as the loop would tell it, noise-free and unfiltered
            x[2] = wrap_angle(x[2])
            points.append(x[:2].copy())
        self.solver_failures, self.recoveries, self.u_prev = kept
        return np.array(points)

    def _lookahead(self, t: int, e: np.ndarray, k: int, state: np.ndarray) -> np.ndarray:
        """argmin over the look-ahead controls of ℓ(e, u) + γ·E[V_{t+1}(e')] with the exact
        Gaussian expectation of the interpolated value. On the report's Euler step the
        expectation factors by axis and every control is scored at once; with another plant
        model the ``REFINE`` best controls by that score are scored again with the plant
        model's next error (from the measured pose and the previous command)."""
        Vn, vfar = self._next(t)
        ref_next = self._ref(k + 1).copy()
        ref = self.refs[k]
        ref_next[2] = ref[2] + wrap_angle(ref_next[2] - ref[2])
        d = error_step(e, self.U, ref, ref_next, self.scenario.dt)  # (nv, nw, 3)
        euler = isinstance(self.model, EulerModel)
        if self._expect is not None:
            EV, stay = self._expect.factored(Vn, d[:, 0, 0], d[:, 0, 1], d[0, :, 2], vfar)
        else:
            EV, stay = self._factored(d, Vn, vfar)
        if stay.max() < 1e-9 and euler:
            return self._fallback(k, state)
        J = (self.u_cost + self.scenario.cost.gamma * EV).reshape(-1)
        U = self.U.reshape(-1, 2)
        if euler:
            return self._control(U[int(np.argmin(J))])
        best = np.argsort(J)[:REFINE]
        return self._refined(U[best], e, ref, ref_next, Vn, vfar, k, state)

    def _factored(self, d: np.ndarray, Vn: np.ndarray, vfar: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """E[V_{t+1}] of every look-ahead control (nv, nw) in numpy, the expectation
        factored by axis (Euler's next error: x and y by v, heading by ω), and the mass
        inside the grid (nv,)."""
        g = self.data.grid
        bx, by, bth = self.bands
        nb = self.effective.noise_band
        sx, wx, ox = hat_gauss_band(g.x, d[:, 0, 0], self.sigma[0], bx, nb)
        sy, wy, oy = hat_gauss_band(g.y, d[:, 0, 1], self.sigma[1], by, nb)
        ith, wth = hat_gauss_periodic(g.theta, d[0, :, 2], self.sigma[2], bth, nb)
        stay = (1.0 - ox) * (1.0 - oy)
        ia = sx[:, None, None] + np.arange(bx)[None, :, None]
        ib = sy[:, None, None] + np.arange(by)[None, None, :]
        G = Vn[ia, ib]  # (nv, bx, by, nθ)
        H = np.einsum("vabc,va,vb->vc", G, wx, wy)
        dense = dense_from_periodic(ith, wth, len(g.theta))
        return H @ dense.T + ((1.0 - stay) * vfar)[:, None], stay

    def _refined(self, U: np.ndarray, e, ref, ref_next, Vn, vfar, k, state) -> np.ndarray:
        """The best of controls ``U`` (P, 2) with the plant model's next error."""
        pose = np.asarray(e, float) + ref
        d = self.model.step(pose, U, self.u_prev, self.scenario.dt) - ref_next  # (P, 3)
        expect = self._expect if self._expect is not None else self._banded
        EV, stay = expect(Vn, d, vfar)
        if stay.max() < 1e-9:
            return self._fallback(k, state)
        J = control_cost(U, self.scenario.cost.R_matrix) + self.scenario.cost.gamma * EV
        return self._control(U[int(np.argmin(J))])

    def _banded(self, Vn: np.ndarray, d: np.ndarray, vfar: float
                ) -> tuple[np.ndarray, np.ndarray]:
        """E[V_{t+1}] at the next errors ``d`` (P, 3) in numpy, and the mass inside."""
        g = self.data.grid
        bx, by, bth = self.bands
        nb = self.effective.noise_band
        sx, wx, ox = hat_gauss_band(g.x, d[:, 0], self.sigma[0], bx, nb)
        sy, wy, oy = hat_gauss_band(g.y, d[:, 1], self.sigma[1], by, nb)
        ith, wth = hat_gauss_periodic(g.theta, d[:, 2], self.sigma[2], bth, nb)
        stay = (1.0 - ox) * (1.0 - oy)
        ia = sx[:, None, None, None] + np.arange(bx)[None, :, None, None]
        ib = sy[:, None, None, None] + np.arange(by)[None, None, :, None]
        G = Vn[ia, ib, ith[:, None, None, :]]  # (P, bx, by, bθ)
        return np.einsum("pabc,pa,pb,pc->p", G, wx, wy, wth) + (1.0 - stay) * vfar, stay

    @staticmethod
    def _control(u: np.ndarray) -> np.ndarray:
        """The control returned (a copy; the loop tells the controller what was applied)."""
        return np.array(u, dtype=float)

    def _stored(self, t: int, e: np.ndarray, k: int, state: np.ndarray) -> np.ndarray:
        g = self.data.grid
        if not (g.x[0] <= e[0] <= g.x[-1] and g.y[0] <= e[1] <= g.y[-1]):
            return self._fallback(k, state)
        i = int(np.argmin(np.abs(g.x - e[0])))
        j = int(np.argmin(np.abs(g.y - e[1])))
        kk = int(np.argmin(np.abs(wrap_angle(g.theta - e[2]))))
        return self._control(self.grid_controls[int(self.data.policy[t, i, j, kk])])

    def _fallback(self, k: int, state: np.ndarray) -> np.ndarray:
        """Off the grid: back towards the reference around obstacles and walls (and count
        it as a recovery)."""
        self.recoveries += 1
        refs = np.array([self._ref(k + j) for j in range(1, RECOVERY_STEPS + 1)])
        return self._control(recovery_control(self._recovery, np.asarray(state, dtype=float),
                                              self.u_prev, refs, self._recovery_U))

    def counters(self) -> dict[str, int]:
        return {"recoveries": self.recoveries}

    def info(self) -> dict:
        g = self.data.grid
        inf = self.data.info
        return {"gpi": {
            "policy_source": self.source, "online": self.options.online,
            "grid": g.describe(), "n_states": g.n_states, "n_controls": g.n_controls,
            "iterations": inf.get("iterations"), "residual": inf.get("residual"),
            "solve_time_s": inf.get("solve_time_s"), "recoveries": self.recoveries,
            "grid_reduced": inf.get("grid_reduced"),
        }}
