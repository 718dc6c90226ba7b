"""Prediction models of the plants: the discrete step each controller plans with.

A plant model predicts one control period of a plant::

    x_{t+1} = F(x_t, u_t, u_{t-1})

from the pose ``x = (px, py, θ)``, the command ``u = (v, ω)`` applied now and the command
``u_prev`` applied over the previous period (a plant whose actuators take time to follow a
command remembers it; a memoryless model ignores it). Each simulator names the model that
matches it (:meth:`tracking.plants.base.Simulator.prediction_model`): the kinematic plant's is
the report's Euler step exactly, MuJoCo's is identified from its compiled MJCF
(:mod:`tracking.plants.identify`). Controllers take the model of the plant they are built for.

Every method works, like :mod:`tracking.problem.dynamics`, on numpy arrays (any leading batch shape,
the pose or control on the last axis) and on CasADi column vectors, so CEC's constraints,
GPI's transitions and the safety checks use the one definition.

``path(x, u, u_prev, dt, n)`` gives the poses at n evenly spaced instants inside the step
(s·dt for s = 1/n, 2/n, …, 1; the last one is ``step``): the swept path that collision
checks need, since a step of 0.5 s at 1 m/s covers 0.5 m, more than any margin.
"""

from __future__ import annotations

import hashlib
import json
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from tracking.problem.dynamics import _join, _lib, _split, unicycle_step


class PlantModel(ABC):
    """The discrete prediction model of one plant."""

    name: ClassVar[str]
    #: True when ``step`` depends on ``u_prev`` (the actuators have a response time).
    uses_previous_command: ClassVar[bool] = False
    #: True for a plant whose body moves continuously and touches obstacles along the way
    #: (MuJoCo), so collision checks need the swept path; False for the report's plant,
    #: which jumps from sample to sample and is judged at the samples.
    swept: ClassVar[bool] = False

    @abstractmethod
    def step(self, x: Any, u: Any, u_prev: Any, dt: float) -> Any:
        """The pose after one control period ``dt`` with command ``u`` after ``u_prev``."""

    @abstractmethod
    def path(self, x: Any, u: Any, u_prev: Any, dt: float, n: int) -> list:
        """The poses at s·dt, s = 1/n, …, 1 along the step (a list of n poses)."""

    def path_array(self, x: Any, u: Any, u_prev: Any, dt: float, n: int) -> np.ndarray:
        """:meth:`path` on numbers, stacked: poses of shape (..., n, 3) for inputs
        broadcast over their leading axes. A model whose step costs many numpy operations
        evaluates it through a CasADi function of :meth:`path` instead (the same
        equations, built once per dt and n)."""
        return np.stack(self.path(*path_inputs(x, u, u_prev), dt, n), axis=-2)

    def params(self) -> dict[str, Any]:
        """The model's parameters, for result files and fingerprints."""
        return {}

    def chord_deviation(self, dt: float, u_min, u_max, n: int = 9) -> float:
        """The largest distance [m] between the path of one step and the straight chord
        between its end points, over an n-per-axis grid of commands and previous commands
        in the box (position only; the pose starts at the origin, heading 0 — the model is
        invariant to both). A collision check on the chord with this much more clearance
        covers the path."""
        lo, hi = np.asarray(u_min, float), np.asarray(u_max, float)
        axes = [np.linspace(lo[i % 2], hi[i % 2], n) for i in range(4)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 4)
        u, u_prev = grid[:, :2], grid[:, 2:]
        x0 = np.zeros((len(grid), 3))
        pts = np.stack([p[..., :2] for p in self.path(x0, u, u_prev, dt, 16)], axis=1)
        end = pts[:, -1][:, None, :]
        length2 = np.maximum(np.sum(end * end, axis=-1, keepdims=True), 1e-12)
        s = np.clip(np.sum(pts * end, axis=-1, keepdims=True) / length2, 0.0, 1.0)
        return float(np.max(np.linalg.norm(pts - s * end, axis=-1)))

    def fingerprint(self) -> str:
        """A short hash of the model's kind and parameters (cache keys of GPI policies)."""
        text = json.dumps({"name": self.name, "params": self.params()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "params": self.params(), "fingerprint": self.fingerprint()}

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.params() == self.params()

    def __hash__(self) -> int:
        return hash((type(self).__name__, self.fingerprint()))


class EulerModel(PlantModel):
    """The report's step, x + dt·[cos θ·v, sin θ·v, ω]
    (:func:`tracking.problem.dynamics.unicycle_step`): exactly the kinematic plant. Its path is
    the straight segment the step jumps along."""

    name = "euler"

    def step(self, x: Any, u: Any, u_prev: Any, dt: float) -> Any:
        return unicycle_step(x, u, dt)

    def path(self, x: Any, u: Any, u_prev: Any, dt: float, n: int) -> list:
        return [unicycle_step(x, u, dt * (i + 1) / n) for i in range(n)]

    def path_array(self, x: Any, u: Any, u_prev: Any, dt: float, n: int) -> np.ndarray:
        """:meth:`path` for all n instants at once: the same operations on the same
        numbers (so the same bits), without a step call per instant (the safety filters'
        hot path)."""
        x, u, _ = path_inputs(x, u, u_prev)
        s = dt * np.arange(1, n + 1) / n  # (n,): dt·(i+1)/n, as path() computes it
        th, v, om = x[..., 2:3], u[..., 0:1], u[..., 1:2]
        return np.stack([x[..., 0:1] + s * np.cos(th) * v, x[..., 1:2] + s * np.sin(th) * v,
                         th + s * om], axis=-1)

    def chord_deviation(self, dt: float, u_min, u_max, n: int = 9) -> float:
        return 0.0  # the step is the straight segment itself


def arc_displacement(th: Any, v: Any, dth: Any, dt: float):
    """Exact displacement (dx, dy) of a unicycle that starts at heading ``th`` and turns by
    ``dth`` over ``dt`` at constant speed ``v`` along a circular arc: the chord
    v·dt·sinc(dth/2)·(cos, sin)(th + dth/2). Smooth at dth = 0 (series below 1e-3 rad)."""
    m = _lib(th, v, dth)
    half = 0.5 * dth
    if m is np:
        with np.errstate(invalid="ignore", divide="ignore"):
            sinc = np.where(np.abs(half) < 1e-3, 1.0 - half * half / 6.0,
                            np.sin(half) / np.where(half == 0, 1.0, half))
    else:
        sinc = m.if_else(m.fabs(half) < 1e-3, 1.0 - half * half / 6.0, m.sin(half) / half)
    chord = v * dt * sinc
    return chord * m.cos(th + half), chord * m.sin(th + half)


class ArcModel(PlantModel):
    """The exact unicycle over dt with the command held: a circular arc (a memoryless
    model of a plant whose wheels reach the command at once)."""

    name = "arc"

    def step(self, x: Any, u: Any, u_prev: Any, dt: float) -> Any:
        return self.path(x, u, u_prev, dt, 1)[-1]

    def path(self, x: Any, u: Any, u_prev: Any, dt: float, n: int) -> list:
        px, py, th = _split(x, 3)
        v, om = _split(u, 2)
        out = []
        for i in range(n):
            h = dt * (i + 1) / n
            dx, dy = arc_displacement(th, v, om * h, h)
            out.append(_join(px + dx, py + dy, th + om * h))
        return out


__all__ = ["ArcModel", "EulerModel", "PlantModel", "arc_displacement"]


def path_inputs(x: Any, u: Any, u_prev: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A path's inputs as float arrays broadcast to their common leading axes: poses
    (..., 3), commands and previous commands (..., 2); no previous command means ``u``."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    up = u if u_prev is None else np.asarray(u_prev, dtype=float)
    if x.ndim == u.ndim == up.ndim == 1:
        return x, u, up  # one pose: nothing to broadcast (the filters' hot path)
    lead = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], up.shape[:-1])
    return tuple(np.broadcast_to(a, lead + a.shape[-1:]) for a in (x, u, up))  # type: ignore[return-value]
