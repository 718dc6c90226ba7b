"""Safety for any controller: a clearance check on the plant's model, a safety filter that
wraps a controller, and an obstacle-aware recovery law (GPI uses it off its grid).

Everything here predicts with the plant's own model (:class:`tracking.plants.prediction.PlantModel`,
given to :meth:`Controller.reset`), passing the command applied over the previous period,
and checks the *swept* path (``model.path``, ``path_samples`` poses per step), not only the
poses at the control instants: a step of 0.5 s at 1 m/s covers 0.5 m.

**The check (a discrete-time control barrier function on a backup manoeuvre).** Let h be the
clearance of the footprint to every obstacle and wall and h₀ the clearance now. The *tube*

    b(s) = m + sag + z·σ·√min(s, s_max)          (s: periods ahead)

is the clearance a prediction s periods ahead must keep: the ``margin`` m, the chord
``sag`` the path sampling can miss (:func:`chord_sag`), and the spread of the plant's noise
(σ: the scenario's position σ, z = ``noise_z``, s_max = ``tube_periods``). A control u is
*admissible* when, after the step with u, some backup manoeuvre (v ∈ {v_min, v_max}, ω ∈
{ω_min, 0, ω_max}, held ``backup_steps`` periods) exists along which every sampled pose
keeps

    h(s) ≥ b(s) + (1 − κ)^s · (h₀ − b(1))          (κ = ``decay``)

Inside the tube (noise pushed the robot in) this asks the robot to win back a share κ of the
shortfall each period; outside it (``approach``) it lets one period close at most a share
κ of the gap, so the robot slows as it nears an obstacle instead of arriving at speed. The
*score* of u is the worst slack of that inequality; admissible means score ≥ 0.

**The filter** (:class:`SafetyFilter`) keeps the nominal control when it is admissible (one
check, skipped when nothing is within reach); otherwise it applies the admissible control of
a grid (``n_v`` × ``n_w``, plus the nominal's ω at every grid speed and the nominal's v at
every grid ω) nearest the nominal one in range-normalised distance, or, when none is
admissible, the best way out (:meth:`ClearanceCheck.best_escape`). Each replaced control
counts as an intervention.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tracking.controllers.base import Controller, Wrapper
from tracking.controllers.clearance import (
    AVOIDING_DELTA,
    BLIND_DELTA,
    BLIND_MARGIN,
    ClearancePolicy,
    filter_delta,
)
from tracking.core.errors import OptionError
from tracking.plants.prediction import PlantModel
from tracking.problem.dynamics import wrap_angle
from tracking.problem.scenario import Scenario

ESCAPE_TIEBREAK = 0.05  # weight of where a backup ends against its worst slack
ESCAPE_TOLERANCE = 0.005  # [m] ways out this close to the best count as equally good
# With more than NEAR_MIN obstacles and TILED_POINTS points, each sampled pose's clearance
# is taken over the obstacles that can be its nearest (those of its TILE-sided tile): the
# same values, at 100 small obstacles a fraction of the time (ClearanceCheck.clearance).
NEAR_MIN = 8
TILED_POINTS = 256
TILE = 0.3  # [m]
RECOVERY_BARRIER = 10.0  # metres of distance to the reference per metre inside the tube


@dataclass(frozen=True)
class SafetyOptions:
    """``--set safety.KEY=VALUE``: the safety filter, and the check GPI's recovery shares."""

    filter: bool = False  # wrap the controller in the safety filter
    # [m] the filter's margin (its meaning: ClearancePolicy, controllers/clearance.py);
    # -1: by controller, BLIND_MARGIN for one blind to obstacles, 0 for one that is not
    margin: float = -1.0
    noise_z: float = 2.0  # z: the tube grows by z·σ·√s over s periods (σ: the scenario's)
    tube_periods: float = 1.0  # ... up to this many periods (a robot standing still
    # facing an obstacle needs more room the longer its escape takes)
    decay: float = 0.85  # κ: share of a shortfall below the tube won back per period
    approach: bool = True  # ... and, outside the tube, the most of the gap one period
    # may close (the discrete CBF both ways: the robot slows as it nears an obstacle)
    backup_steps: int = 1  # periods of the backup manoeuvre checked after the step
    path_samples: int = 2  # poses per period on the swept path, at least (more near small
    # obstacles; the chord sag between two samples is added to the tube)
    reach_factor: float = 1.2  # far-away skip: the plant moves at most this × max |v|
    n_v: int = 6  # control grid searched when the nominal control is not admissible
    n_w: int = 11
    # the filter: "probability" (a computed probability of staying clear: no CEC or GPI
    # run of the regression and held-out sets collides under it, one baseline run touches
    # for a step), "kernel" (a computed robust viability kernel), both in
    # tracking.controllers.kernel_filter, or
    # "sampled" (this module's barrier check on backup manoeuvres, nothing computed);
    # docs/safety.md
    method: Literal["sampled", "kernel", "probability"] = "probability"
    k: float = 3.0  # kernel: the disturbance box is ±k·σ plus the model's error bound
    # probability: the most probability of a collision kept to ... (-1: by controller,
    # BLIND_DELTA for one blind to obstacles, AVOIDING_DELTA for one that avoids them)
    delta: float = -1.0
    horizon: int = 20  # ... over this many periods

    def __post_init__(self):
        if not (math.isfinite(self.margin) and (self.margin >= 0 or self.margin == -1)):
            raise OptionError("margin", f"must be a finite number >= 0 [m], or -1 (by "
                              f"controller), got {self.margin}")
        for key in ("noise_z", "tube_periods"):
            v = getattr(self, key)
            if not (math.isfinite(v) and v >= 0):
                raise OptionError(key, f"must be a finite number >= 0, got {v}")
        if not (math.isfinite(self.reach_factor) and self.reach_factor >= 1.0):
            raise OptionError("reach_factor", f"must be a number >= 1, got {self.reach_factor}")
        if not (math.isfinite(self.decay) and 0.0 < self.decay <= 1.0):
            raise OptionError("decay", f"must be in (0, 1], got {self.decay}")
        if not (math.isfinite(self.k) and self.k > 0):
            raise OptionError("k", f"must be a number > 0, got {self.k}")
        if not (math.isfinite(self.delta) and (0.0 < self.delta < 1.0 or self.delta == -1)):
            raise OptionError("delta", f"must be a probability in (0, 1), or -1 (by "
                              f"controller), got {self.delta}")
        if self.horizon < 1:
            raise OptionError("horizon", f"must be an integer >= 1, got {self.horizon}")
        for key, low in (("backup_steps", 0), ("path_samples", 1), ("n_v", 2), ("n_w", 2)):
            if getattr(self, key) < low:
                raise OptionError(key, f"must be an integer >= {low}, got {getattr(self, key)}")


def chord_sag(scenario: Scenario, spacing: float) -> float:
    """How far below the clearance of its two ends a straight segment of length ``spacing``
    can pass an obstacle (the circle's sagitta; 0 for walls): what sampling the swept path
    every ``spacing`` metres can miss."""
    half = 0.5 * spacing
    sag = 0.0
    for _, _, r in scenario.arena.obstacles:
        R = r + scenario.robot.radius
        sag = max(sag, R - math.sqrt(R * R - half * half) if half < R else R)
    return sag


def swept(model: PlantModel, x: Any, U: np.ndarray, u_prev: Any, dt: float,
          n: int) -> np.ndarray:
    """Poses at n instants inside one period from ``x`` under each control of ``U``
    (broadcast over leading axes): shape (..., n, 3)."""
    U = np.asarray(U, dtype=float)
    return model.path_array(x, U, u_prev, dt, n)


class ClearanceCheck:
    """The barrier check of the module docstring for one scenario and plant model."""

    def __init__(self, scenario: Scenario, model: PlantModel, options: SafetyOptions):
        self.arena = scenario.arena
        self.radius = scenario.robot.radius
        self.dt = scenario.dt
        self.model = model
        self.options = options
        lo, hi = scenario.robot.u_min, scenario.robot.u_max
        self.u_min, self.u_max = lo, hi
        self._grid: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # grid()'s
        o = options
        if o.margin < 0:
            raise ValueError("ClearanceCheck: the margin must be resolved first "
                             "(ClearancePolicy.filter_margin), got -1")
        margin = o.margin
        # A pose moves at most reach_factor × max |v| × time.
        self.reach = o.reach_factor * float(np.max(np.abs([lo[0], hi[0]]))) * self.dt
        # samples close enough that the chord sag stays below a tenth of the smallest
        # obstacle (grown by the footprint), and at least path_samples of them
        radii = [r + self.radius for _, _, r in self.arena.obstacles]
        self.n = n = max(o.path_samples, math.ceil(1.15 * self.reach / min(radii, default=1e9)))
        w = sorted({float(lo[1]), float(np.clip(0.0, lo[1], hi[1])), float(hi[1])})
        v = sorted({float(lo[0]), float(hi[0])})
        self.backups = np.array([[vi, wi] for vi in v for wi in w])  # (B, 2)
        # times s (in periods) of every sampled pose: the step, then the backup periods
        s = np.arange(1, (1 + o.backup_steps) * n + 1) / n
        sigma = float(max(scenario.noise.sigma[0], scenario.noise.sigma[1]))
        self.sag = chord_sag(scenario, self.reach / n)
        self.tube = margin + self.sag + o.noise_z * sigma * np.sqrt(np.minimum(s,
                                                                         o.tube_periods))
        self.keep = (1.0 - o.decay) ** s
        self.s = s
        obs = np.array(self.arena.obstacles, dtype=float).reshape(-1, 3)
        self._centers, self._radii = obs[:, :2], obs[:, 2] + self.radius
        xmin, xmax, ymin, ymax = self.arena.bounds
        self._low = np.array([xmin, ymin]) + self.radius
        self._high = np.array([xmax, ymax]) - self.radius
        self._circles = [(float(c[0]), float(c[1]), float(r))
                         for c, r in zip(self._centers, self._radii, strict=True)]
        self._box = (*self._low.tolist(), *self._high.tolist())

    def clearance_one(self, x: float, y: float) -> float:
        """:meth:`clearance` of one position, in plain arithmetic (the same value to the
        bit: the same operations in the same order)."""
        lx, ly, hx, hy = self._box
        clear = min(min(x - lx, hx - x), min(y - ly, hy - y))
        for cx, cy, r in self._circles:
            dx, dy = x - cx, y - cy
            clear = min(clear, math.sqrt(dx * dx + dy * dy) - r)
        return clear

    def clearance(self, p: Any) -> np.ndarray:
        """:meth:`ArenaConfig.clearance` of positions ``p`` (..., 2) with the footprint, in
        one vectorised expression (the filter's hot path). With more than NEAR_MIN
        obstacles and many points, each point is measured against the obstacles that can
        be its nearest only (:func:`_tile_candidates`): the same values, exactly."""
        p = np.asarray(p, dtype=float)
        walls = np.minimum(p - self._low, self._high - p).min(axis=-1)
        if not len(self._radii):
            return walls
        if (len(self._radii) <= NEAR_MIN or p.size < 2 * TILED_POINTS
                or not np.isfinite(p).all()):
            return np.minimum(self._obstacles(p, self._centers, self._radii), walls)
        flat = p.reshape(-1, 2)
        tile, cand = _tile_candidates(flat, self._centers, self._radii)
        idx = cand[tile]  # (points, K): each point's candidates (padded with a repeat)
        d = flat[:, None, :] - self._centers[idx]
        obstacles = (np.sqrt((d * d).sum(-1)) - self._radii[idx]).min(axis=-1)
        return np.minimum(obstacles.reshape(p.shape[:-1]), walls)

    @staticmethod
    def _obstacles(p: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """The smallest clearance of each position ``p`` (..., 2) to the given circles."""
        d = p[..., None, :] - centers
        return (np.sqrt((d * d).sum(-1)) - radii).min(axis=-1)

    def out_of_reach(self, h0: float) -> bool:
        """True when no pose of the look-ahead can break its bound from clearance ``h0``
        (a pose moves at most ``reach`` a period): then every control is admissible and the
        check can be skipped; it never changes an answer."""
        return bool(np.all(h0 - self.reach * self.s >= self.bound(h0)))

    def bound(self, h0: float) -> np.ndarray:
        """The clearance each sampled pose must keep, from the clearance ``h0`` now."""
        n = self.n
        short = float(self.tube[n - 1]) - h0
        if short >= 0.0:  # inside the tube: win back a share κ of the shortfall a period
            return self.tube - self.keep * short
        if not self.options.approach:
            return self.tube
        # outside: close at most a share κ of the gap a period, judged at the period's
        # end and after (inside the step the tube alone, so a path may round an obstacle)
        out = self.tube - self.keep * short
        out[:n - 1] = self.tube[:n - 1]
        return out

    def _slacks(self, x: np.ndarray, U: np.ndarray, u_prev: np.ndarray, h0: float | None):
        """The step with each control of ``U`` (M, 2), then every backup from its end: the
        slack of each sampled pose against its bound, (M, n) for the step and
        (M, B, backup_steps·n) for the backups, and the step's end poses (M, 3)."""
        o = self.options
        n = self.n
        if h0 is None:
            h0 = float(self.clearance(x[:2]))
        bound = self.bound(h0)
        P = swept(self.model, x, U, u_prev, self.dt, n)  # (M, n, 3)
        M, nb = len(U), len(self.backups)
        parts = [P[..., :2].reshape(M, -1)]
        xb = np.broadcast_to(P[:, None, -1, :], (M, nb, 3))
        ub_prev = np.broadcast_to(U[:, None, :], (M, nb, 2))
        B = np.broadcast_to(self.backups[None, :, :], (M, nb, 2))
        for _ in range(o.backup_steps):
            Pb = swept(self.model, xb, B, ub_prev, self.dt, n)  # (M, B, n, 3)
            parts.append(Pb[..., :2].reshape(M, -1))
            xb, ub_prev = Pb[..., -1, :], B
        clear = self.clearance(np.concatenate(parts, axis=1).reshape(M, -1, 2))  # one call
        step = clear[:, :n] - bound[:n]
        backup = (clear[:, n:].reshape(M, o.backup_steps, nb, n).transpose(0, 2, 1, 3)
                  .reshape(M, nb, -1) - bound[n:])
        return step, backup, P[:, -1, :]

    def score(self, x: np.ndarray, U: np.ndarray, u_prev: np.ndarray,
              h0: float | None = None) -> np.ndarray:
        """The barrier slack of each control of ``U`` (M, 2) from pose ``x`` after command
        ``u_prev``: (M,), admissible where >= 0."""
        step, backup, _ = self._slacks(x, U, u_prev, h0)
        slack = step.min(axis=-1)
        if backup.shape[-1]:
            slack = np.minimum(slack, backup.min(axis=-1).max(axis=-1))
        return slack

    def best_escape(self, x: np.ndarray, U: np.ndarray, u_prev: np.ndarray,
                    h0: float | None = None, nominal: np.ndarray | None = None) -> int:
        """When no control is admissible (noise pushed the robot deep into the tube): the
        index of the control that sets up the best way out: the worst slack along the step
        and its best backup, ties broken by the slack that backup ends with and the
        clearance a period straight ahead (each weighted ESCAPE_TIEBREAK, so a path through
        an obstacle never wins by where it ends); of those within ESCAPE_TOLERANCE of the
        best, the one nearest ``nominal`` when given."""
        step, backup, end = self._slacks(x, U, u_prev, h0)
        worst = step.min(axis=-1)
        if backup.shape[-1]:
            value = (np.minimum(worst[:, None], backup.min(-1))
                     + ESCAPE_TIEBREAK * backup[..., -1]).max(axis=-1)
        else:
            value = worst + ESCAPE_TIEBREAK * step[:, -1]
        # what lies a period ahead at full speed after the step: turning in place, face
        # free space the short way round
        ahead = np.broadcast_to(np.array([self.u_max[0], 0.0]), U.shape)
        probe = self.model.step(end, ahead, U, self.dt)
        value = value + ESCAPE_TIEBREAK * self.clearance(probe[..., :2])
        if nominal is None:
            return int(np.argmax(value))
        # among the ways out about as good as the best, the one nearest the nominal control
        near = value >= value.max() - ESCAPE_TOLERANCE
        d = (((U - nominal) / (self.u_max - self.u_min)) ** 2).sum(-1)
        return int(np.argmin(np.where(near, d, np.inf)))

    def grid(self, nominal: np.ndarray | None = None) -> np.ndarray:
        """The candidate controls: the ``n_v`` × ``n_w`` grid over the ranges, plus the
        nominal's ω at each grid speed and its v at each grid ω."""
        if self._grid is None:  # made once: the options and ranges do not change
            o = self.options
            v = np.linspace(self.u_min[0], self.u_max[0], o.n_v)
            w = np.linspace(self.u_min[1], self.u_max[1], o.n_w)
            self._grid = (v, w, np.stack(np.meshgrid(v, w, indexing="ij"), -1).reshape(-1, 2))
        v, w, base = self._grid
        parts = [base]
        if nominal is not None:
            parts.append(np.stack([v, np.full_like(v, nominal[1])], -1))
            parts.append(np.stack([np.full_like(w, nominal[0]), w], -1))
        return np.concatenate(parts)


class SafetyFilter(Wrapper):
    """Any controller, its control checked and replaced when unsafe (module docstring).

    A :class:`~tracking.controllers.base.Wrapper`: it keeps the wrapped controller's name;
    ``info()`` adds a ``safety`` table and ``counters()`` the ``interventions`` of the run."""

    Options = SafetyOptions

    def reset(self, scenario: Scenario, model: PlantModel | None = None) -> None:
        super().reset(scenario, model)
        self.margin = ClearancePolicy.from_options(scenario, safety=self.options) \
            .filter_margin(self.inner.avoids_obstacles)
        self.check = ClearanceCheck(scenario, self.model,
                                    dataclasses.replace(self.options, margin=self.margin))
        span = scenario.robot.u_max - scenario.robot.u_min
        self._scale = 1.0 / span

    def filter(self, state: np.ndarray, nominal: np.ndarray, k: int = 0) -> np.ndarray:
        """The nominal control if admissible, else the nearest admissible one (or the best
        scored); counts an intervention when it replaces the nominal."""
        check = self.check
        h0 = float(check.clearance(state[:2]))
        if check.out_of_reach(h0):
            return nominal
        if check.score(state, nominal[None, :], self.u_prev, h0)[0] >= 0.0:
            return nominal
        U = check.grid(nominal)
        s = check.score(state, U, self.u_prev, h0)
        ok = s >= 0.0
        if ok.any():
            d = (((U - nominal) * self._scale) ** 2).sum(-1)
            i = int(np.argmin(np.where(ok, d, np.inf)))
        else:
            i = check.best_escape(state, U, self.u_prev, h0, nominal)
        self.interventions += 1
        return U[i].copy()

    def info(self) -> dict[str, Any]:
        return self.safety_info()


def recovery_control(check: ClearanceCheck, state: np.ndarray, u_prev: np.ndarray,
                     refs: np.ndarray, U: np.ndarray) -> np.ndarray:
    """An obstacle-aware way back to the reference: each control of ``U`` (M, 2) held for
    ``len(refs)`` periods on the plant's model. Among the admissible ones (the barrier
    check of the first period), the one that ends nearest the reference ``refs[-1]``
    (position, plus its heading error on a 0.25 m lever), with a penalty for dipping into
    the tube and no path that collides in a later period; when none is admissible, the
    best way out (:meth:`ClearanceCheck.best_escape`)."""
    ok = check.score(state, U, u_prev) >= 0.0
    if not ok.any():
        return U[check.best_escape(state, U, u_prev)].copy()
    x = np.broadcast_to(np.asarray(state, dtype=float), (len(U), 3))
    up = np.broadcast_to(u_prev, U.shape)
    worst = np.full(len(U), np.inf)
    for _ in range(len(refs)):
        P = swept(check.model, x, U, up, check.dt, check.n)
        worst = np.minimum(worst, check.clearance(P[..., :2]).min(-1))
        x, up = P[:, -1, :], U
    end = refs[-1]
    dist = np.hypot(x[:, 0] - end[0], x[:, 1] - end[1])
    head = np.abs(wrap_angle(x[:, 2] - end[2]))
    barrier = np.where(worst < 0.0, np.inf, RECOVERY_BARRIER *
                       np.maximum(0.0, float(check.tube.max()) - worst))
    J = np.where(ok, dist + 0.25 * head + barrier, np.inf)
    if not np.isfinite(J).any():  # every admissible hold collides later: the clearest
        J = np.where(ok, -worst, np.inf)
    return U[int(np.argmin(J))].copy()


def wrap_safety(controller: Controller, values: dict[str, Any] | None) -> Controller:
    """``controller`` wrapped in the safety filter when ``safety.filter`` is true in
    ``values`` (the ``--set safety.KEY`` options), else itself."""
    from tracking.core.options import build_options

    options = build_options(SafetyOptions, "safety", values)
    if not options.filter:
        return controller
    module, _, name = FILTERS[options.method].partition(":")
    return getattr(importlib.import_module(module), name)(controller, options)


# The filters by ``safety.method``; the kernel filter builds on this module, so the
# registry imports it when asked (as the controllers' registry does).
FILTERS = {"sampled": "tracking.controllers.safety:SafetyFilter",
           "kernel": "tracking.controllers.kernel_filter:KernelFilter",
           "probability": "tracking.controllers.kernel_filter:ProbabilityFilter"}


__all__ = ["AVOIDING_DELTA", "BLIND_DELTA", "BLIND_MARGIN", "FILTERS", "ClearanceCheck",
           "SafetyFilter", "SafetyOptions", "filter_delta", "recovery_control", "swept",
           "wrap_safety"]


def _tile_candidates(points: np.ndarray, centers: np.ndarray, radii: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """For points (m, 2) and circles: each point's tile (m,) and each tile's candidate
    circles (tiles, K; a short list repeats its first). A circle is a tile's candidate
    when its surface is within 2h of the nearest surface from the tile's centre (h: the
    half-diagonal): for any point of the tile, a circle left out is farther than that
    nearest one (triangle inequality), so the minimum over the candidates is the minimum
    over all."""
    ij = np.floor(points / TILE).astype(np.int64)
    low = ij.min(axis=0)
    ij -= low
    width = int(ij[:, 1].max()) + 1
    keys, tile = np.unique(ij[:, 0] * width + ij[:, 1], return_inverse=True)
    centre = (np.column_stack([keys // width, keys % width]) + low + 0.5) * TILE
    half = TILE * math.sqrt(0.5)
    d = centers[None] - centre[:, None]
    surface = np.sqrt((d * d).sum(-1)) - radii  # (tiles, circles)
    near = surface <= surface.min(axis=1, keepdims=True) + 2.0 * half + 1e-9
    k = int(near.sum(axis=1).max())
    order = np.argsort(~near, axis=1, kind="stable")[:, :k]  # candidates first
    cand = np.where(np.take_along_axis(near, order, axis=1), order, order[:, :1])
    return tile.reshape(-1), cand
