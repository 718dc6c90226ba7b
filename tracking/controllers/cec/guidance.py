"""CEC's global cost-to-go: an obstacle-aware (geodesic) distance to the reference.

CEC's plan is ten steps long and its cost Euclidean: when the reference runs behind an
obstacle, no local gradient of ‖p_t − r_t‖ leads around it, and the plan waits behind the
obstacle. This module measures the distance a robot must travel to reach r_t — the
shortest path through the free space (the arena's floor less every obstacle inflated by
the footprint, and the walls moved in by it) — and gives CEC's cost a *virtual target*
r̃_t in place of r_t wherever the straight line from the plan to r_t is blocked:

    r̃_t = p_t − D(p_t) · û,   û the direction of the shortest path's first leg at p_t,

so ‖p − r̃_t‖ equals the geodesic distance D(p) at the plan's p_t and grows with it along
the path's first leg: the cost pulls the plan around the obstacle, on the side the
shortest path takes. Where the line of sight is clear, r̃_t = r_t and the cost is the
report's, exactly. The line of sight is taken between the free space's nearest points to
p_t and r_t (within the grid's resolution): a reference that runs through an obstacle,
seen from the side it passes, leaves the cost Euclidean, which already pulls the plan to
the obstacle's edge. Taken literally, those views were blocked on the default scenario,
whose reference passes 0.3 m inside an obstacle, and 4-6 guided steps a run cost 4.8 % of
its tracking on MuJoCo (seeds 0-4, measured); with the nearest points, none is guided.

The distances come from Dijkstra (``scipy.sparse.csgraph``) on a grid of the free space
(``resolution`` apart, 16 neighbours: a path's length is within ~3 % of the Euclidean),
one search per reference cell, computed on first use and kept for the run. The first
leg's direction is any-angle: the farthest node of the grid path still visible from p_t
(the taut string's first corner).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from tracking.problem.scenario import Scenario

# The 16 neighbour offsets (one of each ± pair; the graph is undirected).
_OFFSETS = ((0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1))
MAX_FIELDS = 512  # searches kept per run (each ~ 2 × cells × 4 bytes)
# A virtual target only where the shortest path is this much longer than the straight
# line: on 16 generated scenarios of five families, seeds 0-3 (kinematic), 0 gave a mean
# tracking_error of 53.8, 0.1 53.7 and 0.3 52.5 against the Euclidean cost's 53.5.
DETOUR = 0.3


class Geodesic:
    """Shortest-path distances through the free space of one scenario: where the robot's
    centre keeps ``pad`` (footprint and margin) from every obstacle and wall, and
    ``grow`` (n,) more from each obstacle, on a grid ``resolution`` apart."""

    def __init__(self, scenario: Scenario, pad: float, resolution: float = 0.05,
                 grow: np.ndarray | None = None):
        self.h = h = float(resolution)
        arena = scenario.arena
        self.pad = r = float(pad)
        xmin, xmax, ymin, ymax = arena.bounds
        self.lo = np.array([xmin + r, ymin + r])
        self.hi = hi = np.array([xmax - r, ymax - r])
        self.shape = nx, ny = tuple(int(n) + 1 for n in np.floor((hi - self.lo) / h))
        obs = np.asarray(arena.obstacles, float).reshape(-1, 3)
        self.centers, self.radii = obs[:, :2], obs[:, 2] + r
        if grow is not None and len(obs):
            self.radii = self.radii + np.asarray(grow, float)
        gx = self.lo[0] + h * np.arange(nx)
        gy = self.lo[1] + h * np.arange(ny)
        self.points = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1)  # (nx, ny, 2)
        self.free = self._free(self.points)
        # For a cell that is not free: the nearest free cell (sources, starts).
        _, idx = ndimage.distance_transform_edt(~self.free, return_indices=True)
        self.nearest_free = np.ravel_multi_index((idx[0], idx[1]), self.shape)
        self.graph = self._graph()
        self._fields: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _free(self, q: np.ndarray) -> np.ndarray:
        """Whether the robot's centre fits at points ``q`` (..., 2)."""
        if not len(self.radii):
            return np.ones(q.shape[:-1], bool)
        d = np.linalg.norm(q[..., None, :] - self.centers, axis=-1)
        return np.all(d >= self.radii, axis=-1)

    def _graph(self):
        """The grid's free cells joined to their 16 neighbours where the step between them
        stays free (checked at its quarter points), weighted by length."""
        nx, ny = self.shape
        ids = np.arange(nx * ny).reshape(nx, ny)
        rows, cols, lengths = [], [], []
        for di, dj in _OFFSETS:
            a = ids[max(0, -di):nx - max(0, di), max(0, -dj):ny - max(0, dj)]
            b = ids[max(0, di):nx + min(0, di), max(0, dj):ny + min(0, dj)]
            a, b = a.ravel(), b.ravel()
            ok = self.free.ravel()[a] & self.free.ravel()[b]
            pa, pb = self.points.reshape(-1, 2)[a], self.points.reshape(-1, 2)[b]
            for s in (0.25, 0.5, 0.75):
                ok &= self._free(pa + s * (pb - pa))
            rows.append(a[ok])
            cols.append(b[ok])
            lengths.append(np.full(int(ok.sum()), self.h * np.hypot(di, dj)))
        n = nx * ny
        rows, cols, lengths = map(np.concatenate, (rows, cols, lengths))
        return coo_matrix((lengths, (rows, cols)), shape=(n, n)).tocsr()

    def cell(self, p: np.ndarray) -> int:
        """The free grid cell nearest the point ``p``."""
        ij = np.clip(np.rint((np.asarray(p, float) - self.lo) / self.h), 0,
                     np.array(self.shape) - 1).astype(int)
        return int(self.nearest_free[ij[0], ij[1]])

    def field(self, source: int) -> tuple[np.ndarray, np.ndarray]:
        """Distances to the cell ``source`` from every cell and each cell's next cell on
        the way there (-9999 at the source and where none leads)."""
        got = self._fields.get(source)
        if got is None:
            if len(self._fields) >= MAX_FIELDS:
                self._fields.pop(next(iter(self._fields)))
            dist, pred = dijkstra(self.graph, directed=False, indices=source,
                                  return_predecessors=True)
            got = self._fields[source] = (dist.astype(np.float32), pred.astype(np.int32))
        return got

    def visible(self, a: np.ndarray, b: np.ndarray, slack: float = 0.0) -> np.ndarray:
        """Whether each segment a→b (..., 2) misses every inflated obstacle (by more than
        −``slack``: a chord between two points of an obstacle's edge cuts it by its sag)."""
        a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
        if not len(self.radii):
            return np.ones(a.shape[:-1], bool)
        ab = (b - a)[..., None, :]
        ac = self.centers - a[..., None, :]
        den = np.maximum((ab * ab).sum(axis=-1), 1e-18)
        s = np.clip((ac * ab).sum(axis=-1) / den, 0.0, 1.0)
        d = ac - s[..., None] * ab
        reach = np.maximum(self.radii * (1.0 - 1e-9) - slack, 0.0)  # squared below
        return np.all((d * d).sum(axis=-1) >= reach * reach, axis=-1)

    def free_points(self, r: np.ndarray) -> np.ndarray:
        """The nearest points of the free space to the points ``r`` (k, 2): ``r`` itself
        where free; else pushed radially out of the one inflated obstacle it is in (the
        exact nearest point) and into the walls' box; the free grid cell nearest it where
        that lands in another obstacle (overlapping ones)."""
        q = np.clip(np.array(r, float).reshape(-1, 2), self.lo, self.hi)
        if len(self.radii):
            off = q[:, None, :] - self.centers
            dist = np.sqrt(np.einsum("kij,kij->ki", off, off))
            inside = dist < self.radii
            if not inside.any():  # in the walls' box and outside every obstacle: free
                return q
            for i, j in zip(*np.nonzero(inside), strict=True):
                u = off[i, j] / dist[i, j] if dist[i, j] > 1e-12 else np.array([1.0, 0.0])
                q[i] = self.centers[j] + u * self.radii[j] * (1.0 + 1e-9)
            q = np.clip(q, self.lo, self.hi)
            for i in np.flatnonzero(~self._free(q)):
                q[i] = self.points.reshape(-1, 2)[self.cell(q[i])]
        return q

    def target(self, p: np.ndarray, r: np.ndarray, detour: float = DETOUR,
               angle: float = 180.0) -> np.ndarray | None:
        """The virtual target r̃ for the plan's point ``p`` and the reference point ``r``
        (module docstring), or None where the straight line between their nearest free
        points is clear within the grid's resolution (or p cannot reach r: no path leads
        there), or where the way round is less than ``detour`` longer than the straight
        line and its first leg turns less than ``angle`` degrees from it. A plan's point
        inside an obstacle (its last, unconstrained stage) is taken at the obstacle's
        edge."""
        p, r = self.free_points(np.stack([p, r]))
        if self.visible(p, r, self.h):
            return None
        return self._round(p, r, detour, angle)

    def _round(self, p: np.ndarray, r: np.ndarray, detour: float, angle: float
               ) -> np.ndarray | None:
        """:meth:`target` for free points ``p`` and ``r`` whose view is blocked."""
        src = self.cell(r)
        dist, pred = self.field(src)
        start = self.cell(p)
        if not np.isfinite(dist[start]):
            return None
        straight = float(np.linalg.norm(r - p))
        own = float(np.linalg.norm(self.points.reshape(-1, 2)[start] - p))
        if angle == 180.0 and own >= 1e-9:
            # Any node w on the way: |w − p| is at most p's way to its cell plus the cells'
            # way to w (edges weighted by length), so the detour is at most this bound; below
            # the threshold (with room for float32 distances) the walk below ends in None,
            # its turn check passing for every w but one exactly behind p. p off every free
            # node (its nearest free cell is one), the walk never steps past a node p sits on.
            bound = (own + float(dist[start])
                     + float(np.linalg.norm(r - self.points.reshape(-1, 2)[src])))
            if bound + 1e-4 < (1.0 + detour) * straight + self.h:
                return None
        path = [start]
        while path[-1] != src and len(path) <= dist.size:
            path.append(int(pred[path[-1]]))
        nodes = self.points.reshape(-1, 2)[path]
        seen = self.visible(p, nodes)
        k = len(path) - 1 if seen.all() else max(int(np.argmin(seen)) - 1, 0)
        w = nodes[k]
        leg = float(np.linalg.norm(w - p))
        if leg < 1e-9:  # p sits on the node: the direction of the next one
            w = nodes[min(k + 1, len(nodes) - 1)]
            leg = float(np.linalg.norm(w - p))
            if leg < 1e-9:
                return None
        rest = float(dist[path[k]]) + float(np.linalg.norm(r - nodes[-1]))
        turn = float(np.dot(w - p, r - p)) / max(leg * straight, 1e-12)
        if (leg + rest < (1.0 + detour) * straight + self.h
                and turn > np.cos(np.radians(angle))):
            return None  # a small detour ahead: the Euclidean cost's gradient goes round it
        return p + (w - p) / leg * (leg + rest)

    def offsets(self, plan: np.ndarray, refs: np.ndarray, detour: float = DETOUR,
                angle: float = 180.0) -> np.ndarray:
        """r_t − r̃_t (T, 2) for the plan's points (T, 2) and the reference points (T, 2):
        zero where the line of sight to the reference's nearest free point is clear (a
        reference inside an obstacle, seen from the side it passes, pulls the plan to the
        obstacle's edge as the Euclidean cost does)."""
        out = np.zeros((len(refs), 2))
        if not len(self.radii):
            return out
        q = self.free_points(np.concatenate([plan, refs]))  # one call for both
        a, b = q[:len(plan)], q[len(plan):]
        # A segment stays within its length of its start: only an obstacle nearer than
        # that can block it (most steps: none, and no segment is tested).
        length = np.sqrt(((b - a) ** 2).sum(axis=-1))
        off = a[:, None, :] - self.centers
        gap = np.sqrt(np.einsum("kij,kij->ki", off, off)) - (self.radii - self.h)
        maybe = np.flatnonzero((gap <= length[:, None]).any(axis=1))
        blocked = maybe[~self.visible(a[maybe], b[maybe], self.h)] if len(maybe) else maybe
        for t in blocked:  # their free points are a[t], b[t], already known blocked
            tgt = self._round(a[t], b[t], detour, angle)
            if tgt is not None:
                out[t] = refs[t] - tgt
        return out


# Built fields by (scenario fingerprint, pad, resolution): a reset on the same scenario, and
# the searches it already ran, are reused.
_CACHE: dict[tuple, Geodesic] = {}
_CACHE_SIZE = 4


def geodesic_for(scenario: Scenario, pad: float, resolution: float,
                 grow: np.ndarray | None = None) -> Geodesic:
    """The :class:`Geodesic` of ``scenario`` for ``pad`` at ``resolution``, its obstacles
    grown by ``grow``, built on first use."""
    extra = np.zeros(0) if grow is None else np.asarray(grow, float)
    key = (scenario.fingerprint(), float(pad), float(resolution), extra.tobytes())
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = Geodesic(scenario, pad, resolution, grow)
    return _CACHE[key]
