"""Polylines drawn on the floor of a video: the reference path and the robots' trails,
each through the fewest points that keep every sample within ``_LINE_TOL`` of it."""

from __future__ import annotations

import numpy as np

_LINE_Z = 0.004  # lines drawn just above the floor [m]
_MAX_PENDING = 1000  # a trail's points since its last vertex, at most
_TRAIL_STEP = 0.02  # [m] between two trail points
# Polylines are drawn through the fewest points that keep every sample within this much
# [m] of them (a pixel of the top view is ~1 cm): each segment is a geom, and 500 of them
# doubled the time of a frame on a CPU (Mesa), measured.
_LINE_TOL = 0.003


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points ``p`` (n, k) to the segment from ``a`` to ``b`` (k,)."""
    ab = b - a
    den = float(ab @ ab)
    s = np.zeros(len(p)) if den <= 0.0 else np.clip((p - a) @ ab / den, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def simplify(points: np.ndarray, tol: float) -> np.ndarray:
    """The points (n, k) of a polyline that keep every point within ``tol`` of the
    polyline through them, ends included (Douglas-Peucker)."""
    keep = np.zeros(len(points), bool)
    keep[[0, -1]] = True
    stack = [(0, len(points) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        d = _segment_distance(points[i + 1:j], points[i], points[j])
        k = int(np.argmax(d))
        if d[k] > tol:
            m = i + 1 + k
            keep[m] = True
            stack += [(i, m), (m, j)]
    return points[keep]


class Trail:
    """A robot's trail on the floor, kept as a polyline as it grows: a point every
    ``_TRAIL_STEP`` of motion, a vertex kept only where the chord to the newest point
    would pass farther than ``_LINE_TOL`` from a point since the last vertex."""

    def __init__(self):
        self._vertices: list[np.ndarray] = []
        self._pending: list[np.ndarray] = []  # the points since the last vertex

    def add(self, pose: np.ndarray) -> None:
        q = np.array([pose[0], pose[1], _LINE_Z])
        last = self._pending[-1] if self._pending else (
            self._vertices[-1] if self._vertices else None)
        if last is None:
            self._vertices.append(q)
            return
        if np.hypot(*(q[:2] - last[:2])) <= _TRAIL_STEP:
            return
        if self._pending and (len(self._pending) >= _MAX_PENDING or _segment_distance(
                np.array(self._pending), self._vertices[-1], q).max() > _LINE_TOL):
            self._vertices.append(self._pending[-1])
            self._pending = []
        self._pending.append(q)

    @property
    def settled(self) -> int:
        """How many of the first points of :meth:`points` stay as they are from now on."""
        return len(self._vertices)

    def points(self, pose: np.ndarray) -> np.ndarray:
        """The polyline's points (n, 3), ending at the robot's ``pose``."""
        tail = self._pending[-1:] + [np.array([pose[0], pose[1], _LINE_Z])]
        return np.array(self._vertices + tail)


__all__ = ["Trail", "simplify"]
