"""The robot's dynamics and the tracking cost, written once.

Every function here works on numpy arrays (any leading batch shape, the state or
control on the last axis) and on CasADi symbols (column vectors), so the kinematic
simulator, the CEC controller and the GPI solver all use this one definition.

State ``x = (px, py, θ)``, control ``u = (v, ω)``, error ``e = (p - r, θ - α)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:  # CasADi is a declared dependency; the import is guarded only to keep numpy use light.
    import casadi as _ca

    _CASADI_TYPES: tuple[type, ...] = (_ca.SX, _ca.MX, _ca.DM)
except ImportError:  # pragma: no cover
    _ca = None
    _CASADI_TYPES = ()


def _is_symbolic(*xs: Any) -> bool:
    return any(isinstance(x, _CASADI_TYPES) for x in xs)


def _lib(*xs: Any):
    """The math namespace (numpy or casadi) that fits the arguments."""
    return _ca if _is_symbolic(*xs) else np


def _split(x: Any, n: int) -> tuple:
    if _is_symbolic(x):
        return tuple(x[i] for i in range(n))
    x = np.asarray(x, dtype=float)
    return tuple(x[..., i] for i in range(n))


def _join(*parts: Any):
    if _is_symbolic(*parts):
        return _ca.vertcat(*parts)
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


def wrap_angle(a: Any):
    """Wrap angles to [-π, π)."""
    if _is_symbolic(a):
        return _ca.atan2(_ca.sin(a), _ca.cos(a))
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def error_state(x: Any, ref: Any) -> np.ndarray:
    """e = (p − r, wrap(θ − α)): states ``x`` against references ``ref`` (numpy, ``(..., 3)``),
    the report's error state with the heading error wrapped to [-π, π)."""
    e = np.asarray(x, dtype=float) - np.asarray(ref, dtype=float)
    e[..., 2] = wrap_angle(e[..., 2])
    return e


def unicycle_step(x: Any, u: Any, dt: float, w: Any = None):
    """f(x, u, w): one Euler step of the differential-drive kinematics, plus noise ``w``.

    x_{t+1} = x_t + dt·[cos θ·v, sin θ·v, ω] + w   (the report's equation, θ not wrapped).
    """
    px, py, th = _split(x, 3)
    v, om = _split(u, 2)
    m = _lib(th, v, om)
    nxt = _join(px + dt * m.cos(th) * v, py + dt * m.sin(th) * v, th + dt * om)
    return nxt if w is None else nxt + w


def error_step(e: Any, u: Any, ref: Any, ref_next: Any, dt: float, w: Any = None):
    """g(t, e, u, w): the error dynamics, derived from ``unicycle_step`` (not a second copy).

    e_{t+1} = e_t + dt·[cos(θ̃+α_t)·v, sin(θ̃+α_t)·v, ω] + (ref_t - ref_{t+1}) + w,
    where ``ref = (r_t, α_t)`` and ``ref_next = (r_{t+1}, α_{t+1})``. Headings are not
    wrapped, so pass unwrapped reference headings along a window.
    """
    return unicycle_step(e + ref, u, dt, w) - ref_next


def position_cost(e: Any, Q: Any):
    """p̃ᵀ Q p̃ for a 2×2 matrix ``Q`` given as nested numbers, an array or a CasADi
    matrix (symbols: a parametric NLP)."""
    ex, ey = _split(e, 2)
    Q = Q if _is_symbolic(Q) else np.asarray(Q, dtype=float)
    return Q[0, 0] * ex * ex + (Q[0, 1] + Q[1, 0]) * ex * ey + Q[1, 1] * ey * ey


# The heading term's forms (``cost.heading``), as functions of c = cos θ̃: each is zero at
# θ̃ = 0, invariant to 2π and largest facing backwards.
#   report   (1 − cos θ̃)²: the report's, quartic near zero (θ̃⁴/4), so small errors are
#            nearly free;
#   wrapped  1 − cos θ̃: quadratic in the wrapped heading error near zero (θ̃²/2).
HEADING_FORMS = {
    "report": lambda c: (1.0 - c) ** 2,
    "wrapped": lambda c: 1.0 - c,
}
# The project's default form (the tuned defaults, README "Tuned defaults"); the report's
# is "report", kept by the built-in `report` scenario.
DEFAULT_HEADING = "wrapped"


def heading_cost(e: Any, q: float, heading: str = DEFAULT_HEADING):
    """q·h(θ̃), the heading term in the form ``heading`` (a key of :data:`HEADING_FORMS`)."""
    th = _split(e, 3)[2]
    m = _lib(th)
    return q * HEADING_FORMS[heading](m.cos(th))


def control_cost(u: Any, R: Any):
    """uᵀ R u."""
    return position_cost(u, R)


def terminal_cost(e: Any, Q: Any, q: float, heading: str = DEFAULT_HEADING):
    """The terminal cost p̃ᵀQp̃ + q·h(θ̃) (the report's with ``heading="report"``)."""
    return position_cost(e, Q) + heading_cost(e, q, heading)


def stage_cost(e: Any, u: Any, Q: Any, q: float, R: Any, heading: str = DEFAULT_HEADING):
    """The stage cost p̃ᵀQp̃ + q·h(θ̃) + uᵀRu (the report's with ``heading="report"``)."""
    return terminal_cost(e, Q, q, heading) + control_cost(u, R)
