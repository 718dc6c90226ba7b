"""The MuJoCo plant's prediction model: the unicycle driven by two velocity-servoed wheels
whose speeds follow the command through a torque-limited response::

    σ = (ω_R + ω_L)/2,  δ = (ω_R − ω_L)/2         wheel speeds in modal form [rad/s]
    τ_i = τ_max · sat(k_v (c_i − ω_i) / τ_max)      servo torque, sat(z) = z / (1 + z⁴)^¼
    J_σ σ̇ = (τ_L + τ_R)/2,  J_δ δ̇ = (τ_R − τ_L)/2
    v = g_v r σ,   ω = (g_ω + g_ωv r σ) · 2rδ/b,    ṗ = v (cos θ, sin θ),  θ̇ = ω

with c = the commanded wheel speeds of (v, ω) (:mod:`tracking.plants.wheels`), r and b the
wheel radius and track width read from the compiled model. One control period starts from
the wheels at the previous command (they reach a held command to within about 1 % in
0.5 s, so that command is the actuators' state) and is integrated by ``substeps`` RK4 steps
of dt/substeps: that grid is the model, whatever is asked of it. ``path(..., n)`` samples it
at s·dt, s = 1/n, …, 1: a point on the grid is the grid's state, one between grid points is
one RK4 step of the remaining fraction from the grid point before it. So
``path(...)[-1]`` is ``step(...)`` exactly for every n, and the point at a given instant
is the same for every n that has it.

The parameters are fitted by :mod:`tracking.plants.identify`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import casadi as ca
import numpy as np

from tracking.core.codegen import compiled_batch
from tracking.plants.prediction import PlantModel, path_inputs
from tracking.problem.dynamics import _is_symbolic, _join, _lib, _split

SUBSTEPS = 5  # RK4 steps per control period
PARAM_NAMES = ("J_sigma", "J_delta", "tau_max", "k_v", "g_v", "g_w", "g_wv")


@dataclass(frozen=True)
class ActuatedUnicycle(PlantModel):
    """The identified model; see the module docstring for the equations."""

    radius: float  # wheel radius r [m]
    track: float  # track width b [m]
    J_sigma: float  # effective inertia of the common wheel mode [kg·m²]
    J_delta: float  # effective inertia of the differential mode [kg·m²]
    tau_max: float  # servo torque limit [N·m]
    k_v: float  # servo gain [N·m·s/rad]
    g_v: float = 1.0  # body speed per wheel speed (slip), v
    g_w: float = 1.0  # body yaw rate per wheel speed difference (slip), ω
    g_wv: float = 0.0  # change of that yaw gain with speed [s/m]
    substeps: int = SUBSTEPS  # RK4 steps per period (a fit is for its count)

    name = "identified"  # type: ignore[misc]
    uses_previous_command = True  # type: ignore[misc]
    swept = True  # type: ignore[misc]

    def params(self) -> dict[str, Any]:
        return asdict(self)

    def __getstate__(self) -> dict[str, Any]:
        """Pickled (sent to a worker, copied) without its built path functions: a compiled
        one holds a loaded library; the copy builds its own on first use."""
        state = dict(self.__dict__)
        state.pop("_path_functions", None)
        return state

    # ------------------------------------------------------------------ dynamics

    def _rhs(self, px, py, th, s, d, cs, cd, m):
        r, b = self.radius, self.track
        eL = (cs - cd) - (s - d)
        eR = (cs + cd) - (s + d)
        zL = self.k_v * eL / self.tau_max
        zR = self.k_v * eR / self.tau_max
        # (1 + z⁴)^¼ as two square roots of 1 + (z²)²: the same function, and its compiled
        # derivatives in CEC's NLP cost 12 % less a solve than pow's (measured, MuJoCo).
        qL, qR = zL * zL, zR * zR
        tL = self.tau_max * zL / m.sqrt(m.sqrt(1.0 + qL * qL))
        tR = self.tau_max * zR / m.sqrt(m.sqrt(1.0 + qR * qR))
        v = self.g_v * r * s
        w = (self.g_w + self.g_wv * r * s) * 2.0 * r * d / b
        return (v * m.cos(th), v * m.sin(th), w, 0.5 * (tL + tR) / self.J_sigma,
                0.5 * (tR - tL) / self.J_delta)

    def _rk4(self, st: list, h: float, cs, cd, m) -> list:
        """One RK4 step of length h from the state ``st`` (pose and wheel modes)."""
        k1 = self._rhs(*st, cs, cd, m)
        k2 = self._rhs(*_axpy(st, 0.5 * h, k1), cs, cd, m)
        k3 = self._rhs(*_axpy(st, 0.5 * h, k2), cs, cd, m)
        k4 = self._rhs(*_axpy(st, h, k3), cs, cd, m)
        slope = [(q1 + 2 * q2 + 2 * q3 + q4) / 6.0
                 for q1, q2, q3, q4 in zip(k1, k2, k3, k4, strict=True)]
        return _axpy(st, h, slope)

    def path(self, x: Any, u: Any, u_prev: Any, dt: float, n: int) -> list:
        px, py, th = _split(x, 3)
        v, om = _split(u, 2)
        if u_prev is None:  # no history: the wheels at the command (a held command)
            u_prev = u
        vp, omp = _split(u_prev, 2)
        m = _lib(px, v, vp)
        r, b = self.radius, self.track
        cs, cd = v / r, om * b / (2.0 * r)
        K = int(self.substeps)
        h = dt / K
        grid = [[px, py, th, vp / r, omp * b / (2.0 * r)]]  # the states at j·h, j = 0..K
        for _ in range(K):
            grid.append(self._rk4(grid[-1], h, cs, cd, m))
        out = []
        for i in range(1, n + 1):  # s = i/n: grid point j = floor(i·K/n), fraction rem/n
            j, rem = divmod(i * K, n)
            st = grid[j] if rem == 0 else self._rk4(grid[j], h * rem / n, cs, cd, m)
            out.append(_join(st[0], st[1], st[2]))
        return out

    def step(self, x: Any, u: Any, u_prev: Any, dt: float) -> Any:
        if _is_symbolic(x, u, u_prev):
            return self.path(x, u, u_prev, dt, 1)[-1]
        return self.path_array(x, u, u_prev, dt, 1)[..., -1, :]  # numbers: the fast way

    def path_array(self, x: Any, u: Any, u_prev: Any, dt: float, n: int) -> np.ndarray:
        """:meth:`path` on numbers through a function of it built once per dt and n:
        compiled C looping over the poses where a C compiler is found (~0.3 µs a pose),
        else a CasADi function (some 40× faster than numpy for one pose, a few times for a
        hundred); the same bits every way."""
        fns = self.__dict__.get("_path_functions")
        if fns is None:  # built once per model, dt and n (not a field: params() skip it)
            fns = {}
            object.__setattr__(self, "_path_functions", fns)
        fn = fns.get((dt, n))
        if fn is None:
            fn = fns[(dt, n)] = _path_function(self, float(dt), int(n))
        inputs = path_inputs(x, u, u_prev)
        lead = inputs[0].shape[:-1]
        return fn(*(a.reshape(-1, a.shape[-1]) for a in inputs)).reshape(lead + (n, 3))


def _path_function(model: ActuatedUnicycle, dt: float, n: int):
    """``model.path`` on rows: (x (m, 3), u (m, 2), u_prev (m, 2)) -> the poses (m, 3n),
    pose after pose. Compiled with the loop in C where a C compiler is found
    (:func:`tracking.core.codegen.compiled_batch`), else CasADi's function called with
    the rows as columns."""
    x, u, up = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("u_prev", 2)
    fn = ca.Function("identified_path", [x, u, up],
                     [ca.horzcat(*model.path(x, u, up, dt, n))])
    batch = compiled_batch(fn, "paths")
    if batch is not None:
        return batch

    def interpreted(*rows: np.ndarray) -> np.ndarray:
        out = np.asarray(fn(*(r.T for r in rows)))  # (3, m·n): m blocks of 3 × n
        m = rows[0].shape[0]
        return out.reshape(3, m, n).transpose(1, 2, 0).reshape(m, 3 * n)

    return interpreted


def _axpy(x: list, a: float, y) -> list:
    """x + a·y, entry by entry (numpy or CasADi)."""
    return [xi + a * yi for xi, yi in zip(x, y, strict=True)]


__all__ = ["PARAM_NAMES", "SUBSTEPS", "ActuatedUnicycle"]
