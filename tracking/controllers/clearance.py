"""The obstacle-distance policy: every clearance that CEC, GPI and the safety filter keep
from obstacles and walls, derived in one place (:class:`ClearancePolicy`).

The user-facing settings stay where they are documented (``cec.margin``,
``cec.chance_eps``, ``cec.chance_stages``, ``cec.escape_margin``, ``safety.margin``,
``gpi.margin``; their defaults live in each Options class); this module gives each of
them its one meaning and computes every distance derived from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

from tracking.problem.dynamics import _ca, _is_symbolic
from tracking.problem.scenario import Scenario

# safety.margin=-1 for a controller blind to obstacles: on the default scenario, seeds
# 0-19, the baseline with the filter touched in 4 of 20 MuJoCo runs at 0, 1 at 0.05, none
# at 0.1 (kinematic: 0, 1, 0); CEC, which keeps its own margin, tracked 40 % worse at 0.1.
BLIND_MARGIN = 0.1
# safety.delta=-1: the probability filter's level by controller (the regression and
# held-out sets, seeds 0-4, both plants, measured). Under a controller blind to obstacles
# (the baseline) 1e-4: one baseline run of the 600 touches, for a step (at 1e-3 two
# kinematic regression runs touched). Under one that avoids obstacles itself (CEC, GPI),
# for which the filter is a backstop, 1e-2: none of their 1,200 runs collides, and a
# tighter level fights their plans (default scenario, kinematic CEC: 140.7 at 1e-4
# against 44.7 alone over seeds 0-2; 71.3 at 1e-3 and 47.7 at 1e-2 over seeds 0-4).
BLIND_DELTA = 1e-4
AVOIDING_DELTA = 1e-2


def filter_delta(delta: float, avoids_obstacles: bool) -> float:
    """The probability filter's δ: ``safety.delta``, or by controller where it is -1."""
    if delta > 0:
        return delta
    return AVOIDING_DELTA if avoids_obstacles else BLIND_DELTA


# In a passage the robot fits through but CEC's pads would close, each side keeps the
# footprint and this share of its half of the spare room (the rest is the centre's lane).
PASSAGE_SHARE = 0.5
# ... a passage it fits through with this many σ of spare room on each side (G/2 − radius):
# on MuJoCo's generated corridors 1-3 mm of it let CEC in, and 8 of 9 runs touched.
PASSAGE_SIGMAS = 2.0


@dataclass(frozen=True)
class Passages:
    """Passages between two sides (obstacles 0..n-1, walls n..n+3): for each, its sides
    ``a`` < ``b``, the ``gap`` G between their surfaces and the gap's midpoint ``mid``."""

    a: np.ndarray  # (m,) int
    b: np.ndarray  # (m,) int
    gap: np.ndarray  # (m,) [m]
    mid: np.ndarray  # (m, 2)

    def __len__(self) -> int:
        return len(self.gap)


@dataclass(frozen=True)
class ClearancePolicy:
    """How far from obstacles and walls the robot is kept, for one scenario and one set of
    settings. Every distance is a clearance [m]; ``*_pad`` ones are measured from the
    robot's centre (they include the footprint ``radius``), the others from the footprint.

    * ``radius``: the footprint (``robot.radius``); a clearance of 0 is contact.
    * ``sigma``: the scenario's position noise σ (the larger of x and y) [m per period].
    * ``margin`` (``cec.margin``): CEC's planning margin. Every constrained stage of CEC's
      plan keeps this much from every obstacle and wall, give or take its slack; it covers
      one period's noise (0.15 m ≈ 3.7σ on the default scenario).
    * ``chance_eps`` ε, ``chance_stages`` S (``cec.chance_*``): the chance-constraint
      tightening. Stage t of the plan keeps :meth:`tightening` (t) = z·σ·(√min(t, S) − 1)
      more, z the normal quantile of 1 − ε: nothing at stage 1 (the margin covers one
      period), the open-loop spread of up to S periods later (the next solves correct the
      rest). ε = 0: off. :meth:`stage_pad` (t) is the whole of it, footprint included.
    * ``escape_margin`` (``cec.escape_margin``): the escape band, beyond the margin. A CEC
      plan that stands still within ``margin`` + this band counts as parked and is offered
      escape guesses (:meth:`parked_pad`); -1: the tightening's largest over the plan's
      stages (a plan waiting there violates its later stages' margins).
    * ``filter_setting`` (``safety.margin``): the safety filter's clearance beyond its
      noise tube; -1 (:meth:`filter_margin`): ``BLIND_MARGIN`` for a controller blind to
      obstacles (the baseline), 0 for one that keeps its own margin (CEC, GPI); the kernel
      filter's is :meth:`kernel_margin`.
    * ``ramp`` (``gpi.margin``): GPI's collision penalty is full at contact and falls
      linearly to nothing at this clearance (:meth:`penalty_share`); 0: a step at contact.

    A setting not given to :meth:`from_options` keeps its neutral value here (no margin,
    no tightening, the filter's margin by controller).
    """

    radius: float = 0.0
    sigma: float = 0.0
    margin: float = 0.0
    chance_eps: float = 0.0
    chance_stages: int = 1
    escape_margin: float = -1.0
    filter_setting: float = -1.0
    ramp: float = 0.0

    @classmethod
    def from_options(cls, scenario: Scenario, *, cec: Any = None, safety: Any = None,
                     gpi: Any = None) -> ClearancePolicy:
        """The policy of ``scenario`` with the settings of any of ``CecOptions``,
        ``SafetyOptions`` and ``GPIOptions`` given."""
        values: dict[str, Any] = {"radius": scenario.robot.radius,
                                  "sigma": max(scenario.noise.sigma[:2])}
        if cec is not None:
            if cec.margin < 0:
                raise ValueError("cec.margin = -1 is resolved by plant first: "
                                 "CecOptions.for_plant(model)")
            values.update(margin=cec.margin, chance_eps=cec.chance_eps,
                          chance_stages=cec.chance_stages, escape_margin=cec.escape_margin)
        if safety is not None:
            values["filter_setting"] = safety.margin
        if gpi is not None:
            values["ramp"] = gpi.margin
        return cls(**values)

    # ------------------------------------------------------------------ CEC
    def tightening(self, t: int) -> float:
        """The chance tightening at stage t [m]: z·σ·(√min(t, S) − 1), 0 when ε = 0."""
        if self.chance_eps <= 0:
            return 0.0
        z = NormalDist().inv_cdf(1.0 - self.chance_eps)
        return z * self.sigma * (np.sqrt(min(t, self.chance_stages)) - 1.0)

    @property
    def margin_pad(self) -> float:
        """Footprint plus margin: the clearance from the centre that CEC's margin keeps."""
        return self.radius + self.margin

    def stage_pad(self, t: int) -> float:
        """Footprint, margin and tightening: what CEC's stage t keeps from the centre."""
        return self.radius + self.margin + self.tightening(t)

    def passages(self, arena: Any, bulge: float = 0.0, widest: float | None = None
                 ) -> Passages:
        """The passages the robot fits through with room for the noise: every two
        obstacles, or obstacle and wall, whose surfaces are G apart with G/2 − (radius +
        ``bulge``) at least ``PASSAGE_SIGMAS``·σ (:class:`Passages`). Obstacles are
        0..n-1, the walls n..n+3 (xmin, xmax, ymin, ymax). ``bulge``: how far the path
        between samples strays from the chord (CEC's ``chord_pad``). ``widest``: the
        largest pad they will cap; a passage wider than twice that plus the bulge caps
        none (:meth:`passage_pad`) and is left out (in a cluttered room, most pairs)."""
        a, b, g, mid = _pairs(arena)
        keep = g / 2.0 - (self.radius + bulge) >= PASSAGE_SIGMAS * self.sigma
        if widest is not None:
            keep &= ~(widest + bulge < g / 2.0)  # as passage_pad tells a pad it caps
        return Passages(a[keep], b[keep], g[keep], mid[keep])

    def closing_growth(self, arena: Any, bulge: float = 0.0) -> np.ndarray:
        """How much to grow each obstacle (n,) [m] beyond the footprint and ``bulge`` so
        that the passages the robot fits through (G/2 ≥ radius + ``bulge``) without the
        noise room :meth:`passages` asks of an open one close, as CEC's pads keep them:
        ``PASSAGE_SIGMAS``·σ on each side of such a passage between two obstacles, twice
        that on the obstacle beside such a passage to a wall; 0 elsewhere, and nothing for
        a passage whose growth would leave an open passage of its obstacles narrower than
        2·``PASSAGE_SIGMAS``·σ for the shortest paths (the least an open one leaves them
        ungrown)."""
        a, b, g, _ = _pairs(arena)
        n = len(np.asarray(arena.obstacles, float).reshape(-1, 3))
        room = g / 2.0 - (self.radius + bulge)
        need = PASSAGE_SIGMAS * self.sigma
        shut = (room >= 0.0) & (room < need)
        # Only a passage whose obstacles have no other such passage: in clutter, where
        # each obstacle has several, growing them walls off whole regions and the shortest
        # paths go round the clutter (MuJoCo, generated mixed-31-024: 309 against 232,
        # measured).
        count = np.bincount(np.concatenate([a[shut], b[shut][b[shut] < n]]), minlength=n)
        shut &= (count[a] == 1) & ((b >= n) | (count[np.minimum(b, n - 1)] == 1))
        grow = _growth(a, b, shut, n, need)
        # A grown obstacle narrows all its passages: where an open one would be left under
        # the width it has ungrown, its obstacles' closed passages are not grown (dropping
        # growth only widens the others, so one pass leaves none too narrow).
        other = np.where(b < n, grow[np.minimum(b, n - 1)], 0.0)
        tight = (room >= need) & (2.0 * room - grow[a] - other < 2.0 * need - 1e-12)
        kept = np.ones(n + 4, bool)
        kept[a[tight]] = False
        kept[b[tight & (b < n)]] = False  # a wall is never grown
        return _growth(a, b, shut & kept[a] & kept[b], n, need)

    def passage_gaps(self, arena: Any, bulge: float = 0.0, near: Any = None,
                     reach: float = 0.0, passages: Passages | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Each obstacle's and each wall's (xmin, xmax, ymin, ymax) narrowest passage
        (:meth:`passages`, or ``passages`` computed before), inf where there is none; with
        points ``near`` (k, 2), only the passages whose midpoint is within G/2 + ``reach``
        of one of them."""
        n = len(arena.obstacles)
        gaps = np.full(n + 4, np.inf)  # obstacles 0..n-1, then the walls
        found = self.passages(arena, bulge) if passages is None else passages
        a, b, g = found.a, found.b, found.gap
        if near is not None and len(g):
            near = np.asarray(near, dtype=float).reshape(-1, 2)
            # Only the passages within reach of the points' bounding circle can be within
            # reach of a point (most of a cluttered room's are not); those are measured.
            centre = near.mean(axis=0)
            spread = float(np.sqrt(((near - centre) ** 2).sum(axis=1)).max())
            off = found.mid - centre
            maybe = np.flatnonzero(np.sqrt((off ** 2).sum(axis=1))
                                   <= g / 2 + reach + spread + 1e-9)
            d = np.linalg.norm(found.mid[maybe, None, :] - near[None], axis=-1).min(axis=1)
            keep = maybe[d <= g[maybe] / 2 + reach]
            a, b, g = a[keep], b[keep], g[keep]
        np.minimum.at(gaps, a, g)
        np.minimum.at(gaps, b, g)
        return gaps[:n], gaps[n:]

    def passage_pad(self, pad: Any, gap: Any, bulge: Any = 0.0, radius: Any = None) -> Any:
        """A side's pad ``pad`` next to its narrowest passage ``gap``: unchanged while the
        passage stays open (pad + bulge < G/2, the path between samples keeping ``bulge``
        more), else the footprint and ``PASSAGE_SHARE`` of its half of the spare room,
        less the bulge: ρ + PASSAGE_SHARE·(G/2 − ρ) − bulge, ρ = radius + bulge (the
        footprint's unless ``radius`` is given), the rest being the centre's lane. Numbers,
        arrays (numpy) or CasADi expressions (CEC's NLP, whose numbers are parameters)."""
        rho = (self.radius if radius is None else radius) + bulge
        symbolic = _is_symbolic(pad, gap, bulge, rho)
        gap = gap if symbolic else np.asarray(gap)
        cap = rho + PASSAGE_SHARE * (gap / 2.0 - rho) - bulge
        if symbolic:
            return _ca.if_else(pad + bulge >= gap / 2.0, cap, pad)
        return np.where(pad + bulge >= gap / 2.0, cap, pad)

    def stage_pads(self, t: int, arena: Any, bulge: float = 0.0
                   ) -> tuple[np.ndarray, np.ndarray]:
        """What CEC's stage t keeps from each obstacle and each wall (xmin, xmax, ymin,
        ymax): :meth:`stage_pad`, or :meth:`passage_pad` on the sides of a passage the
        robot fits through that it would close (:meth:`passage_gaps`)."""
        gaps_o, gaps_w = self.passage_gaps(arena, bulge)
        pad = self.stage_pad(t)
        return (self.passage_pad(pad, gaps_o, bulge), self.passage_pad(pad, gaps_w, bulge))

    def escape_band(self, stages: Any) -> float:
        """The escape band beyond the margin for a plan constraining ``stages``."""
        if self.escape_margin >= 0:
            return self.escape_margin
        return max((self.tightening(t) for t in stages), default=0.0)

    def parked_pad(self, stages: Any) -> float:
        """Footprint, margin and escape band: within this a standstill counts as parked."""
        return self.radius + self.margin + self.escape_band(stages)

    # ------------------------------------------------------------------ the filter
    def filter_margin(self, avoids_obstacles: bool) -> float:
        """The safety filter's margin for a controller that avoids obstacles itself or not."""
        if self.filter_setting >= 0:
            return self.filter_setting
        return 0.0 if avoids_obstacles else BLIND_MARGIN

    def kernel_margin(self) -> float:
        """The kernel filter's margin (``safety.method = kernel``): its disturbance box
        (±kσ and the model's one-step error) stands for the sampled filter's noise tube and
        for ``BLIND_MARGIN`` alike, so -1 means none beyond the footprint; a margin set
        (>= 0) is kept as given."""
        return self.filter_setting if self.filter_setting >= 0 else 0.0

    # ------------------------------------------------------------------ GPI
    def penalty_share(self, clear: np.ndarray) -> np.ndarray:
        """The share of GPI's collision penalty at footprint clearances ``clear``: 1 at 0
        and below, falling linearly to 0 at ``ramp`` (a step at contact when 0)."""
        if self.ramp > 0:
            return np.clip((self.ramp - clear) / self.ramp, 0.0, 1.0)
        return (clear < 0).astype(float)


def _growth(a: np.ndarray, b: np.ndarray, shut: np.ndarray, n: int, need: float
            ) -> np.ndarray:
    """:meth:`ClearancePolicy.closing_growth` of the passages ``shut`` (sides a, b)."""
    grow = np.zeros(n)
    pair = shut & (b < n)
    np.maximum.at(grow, a[pair], need)
    np.maximum.at(grow, b[pair], need)
    wall = shut & (b >= n)
    np.maximum.at(grow, a[wall], 2.0 * need)
    return grow


def _pairs(arena: Any) -> tuple[np.ndarray, ...]:
    """Every two obstacles, and every obstacle and wall: their sides ``a`` < ``b``
    (obstacles 0..n-1, the walls n..n+3: xmin, xmax, ymin, ymax), the gap G between their
    surfaces and its midpoint (m, 2)."""
    obs = np.asarray(arena.obstacles, float).reshape(-1, 3)
    xmin, xmax, ymin, ymax = arena.bounds
    n = len(obs)
    c, r = obs[:, :2], obs[:, 2]
    i, j = np.triu_indices(n, k=1)  # obstacle pairs, i < j
    d = c[j] - c[i]
    dist = np.hypot(d[:, 0], d[:, 1])
    u = d / np.maximum(dist, 1e-12)[:, None]
    g_pair = dist - r[i] - r[j]
    mid_pair = c[i] + u * (r[i] + g_pair / 2)[:, None]
    walls = np.array([(-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0)])
    g_wall = np.column_stack([c[:, 0] - r - xmin, xmax - c[:, 0] - r,
                              c[:, 1] - r - ymin, ymax - c[:, 1] - r])  # (n, 4)
    mid_wall = c[:, None, :] + walls[None] * (r[:, None] + g_wall / 2)[..., None]
    a = np.concatenate([i, np.repeat(np.arange(n), 4)])
    b = np.concatenate([j, np.tile(n + np.arange(4), n)])
    g = np.concatenate([g_pair, g_wall.ravel()])
    mid = np.concatenate([mid_pair, mid_wall.reshape(-1, 2)])
    return a, b, g, mid

__all__ = ["AVOIDING_DELTA", "BLIND_DELTA", "BLIND_MARGIN", "ClearancePolicy", "filter_delta"]
