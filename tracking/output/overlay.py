"""Lines on the floor, drawn into a rendered frame instead of by OpenGL.

A video's polylines (the reference path, the trails, the plan) were one MuJoCo line geom
per segment. On a CPU (Mesa's llvmpipe) each geom cost ~20 µs to set up and draw, and
the main job's frames carried 370 segments on average: 7 ms of a 20 ms frame, growing
with the trail. Here the frame is rendered without them and its depth is read with its
colours. Each polyline is stroked into the pixels in numpy, as OpenGL draws an aliased
wide line: a sample a pixel along its major axis, widened across its minor axis. A pixel
is kept where the depth buffer says the floor is seen there: a robot or an obstacle
standing over the line hides it. Anything drawn over the lines must therefore be opaque,
since transparent geoms leave no depth.

The pixels of a line's settled part (a fixed path, a trail's vertices) are kept from one
frame to the next while the camera stays put: 0.7 ms a frame for the main job's longest
trail and its reference path, against 1.2 ms to stroke the trail alone afresh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tracking.plants._mujoco import mujoco

# A line point is drawn when the surface seen at its pixel is no nearer than this much
# [m] in front of it: the floor, 4 mm under the lines, shows them; anything standing
# more than a centimetre over the floor hides them.
_HIDDEN_ABOVE = 0.006


class FloorLines:
    """Strokes polylines (world points) into frames of ``width`` x ``height`` pixels
    rendered from a fixed camera of ``model``."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int):
        self.width, self.height = width, height
        extent = float(model.stat.extent)
        near = np.float32(model.vis.map.znear * extent)
        far = np.float32(model.vis.map.zfar * extent)
        # metric depth from the reverse-Z depth buffer (as mujoco.Renderer converts it)
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        self._c, self._d = float(np.float32(-0.5) * c - np.float32(0.5)), \
            float(np.float32(-0.5) * d)
        self._near = float(near)
        self._fovy = np.radians(model.cam_fovy)
        self._cache: dict[str, _Stroked] = {}

    def project(self, data: mujoco.MjData, camera: int, points: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (n, 2: column, row, from the top-left corner) of world
        ``points`` (n, 3) seen by fixed camera ``camera`` of ``data``, and their depths
        along its axis [m] (not positive: behind the camera)."""
        return self._image(camera, self._local(data, camera, points))

    @staticmethod
    def _local(data: mujoco.MjData, camera: int, points: np.ndarray) -> np.ndarray:
        """``points`` in the camera's frame: x right, y up, -z ahead."""
        rot = data.cam_xmat[camera].reshape(3, 3)
        return (np.asarray(points, dtype=float) - data.cam_xpos[camera]) @ rot

    def _image(self, camera: int, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        depth = -local[:, 2]
        f = 0.5 * self.height / math.tan(0.5 * float(self._fovy[camera]))
        with np.errstate(divide="ignore", invalid="ignore"):
            u = 0.5 * self.width + f * local[:, 0] / depth
            v = 0.5 * self.height - f * local[:, 1] / depth
        return np.column_stack([u, v]), depth

    def draw(self, rgb: np.ndarray, depth_buffer: np.ndarray, data: mujoco.MjData,
             camera: int, lines: list[Line]) -> None:
        """Stroke ``lines``, in order, into the frame ``rgb`` (top row first) whose raw
        depth buffer (bottom row first, as OpenGL reads it) is ``depth_buffer``."""
        flat_rgb, flat_depth = rgb.reshape(-1, 3), depth_buffer.reshape(-1)
        view = data.cam_xpos[camera].tobytes() + data.cam_xmat[camera].tobytes()
        for line in lines:
            if len(line.points) < 2:
                continue
            pixel, at = self._pixels(line, data, camera, view)
            if not len(pixel):
                continue
            rows, cols = np.divmod(pixel, self.width)
            raw = flat_depth[(self.height - 1 - rows) * self.width + cols].astype(np.float64)
            with np.errstate(divide="ignore"):
                seen = self._d / (raw + self._c)  # the depth of the surface shown there
            keep = at <= seen + _HIDDEN_ABOVE
            flat_rgb[pixel[keep]] = np.round(255.0 * np.asarray(line.rgba[:3])).astype(np.uint8)

    def _pixels(self, line: Line, data: mujoco.MjData, camera: int, view: bytes
                ) -> tuple[np.ndarray, np.ndarray]:
        """The pixels (flat indices) ``line`` covers and its depth at each: its first
        ``stable`` points from the cache while the view is the same, the rest now."""
        width = int(round(line.width))
        stable = min(line.stable, len(line.points)) if line.key is not None else 0
        cached = self._cache.get(line.key) if stable else None
        if cached is None or cached.view != view or cached.width != width \
                or cached.done > stable:
            cached = _Stroked(view, width) if stable else None
            if stable:
                self._cache[line.key] = cached
        parts: list[tuple[np.ndarray, np.ndarray]] = []
        start = 0
        if cached is not None:
            if stable > cached.done:  # the segments the cache lacks, from its last point
                first = max(cached.done - 1, 0)
                cached.add(*self._stroke(data, camera, line.points[first:stable], width))
                cached.done = stable
            parts.append((cached.pixel, cached.at))
            start = stable - 1
        if len(line.points) - start >= 2:
            parts.append(self._stroke(data, camera, line.points[start:], width))
        return np.concatenate([p for p, _ in parts]), np.concatenate([a for _, a in parts])

    def _stroke(self, data: mujoco.MjData, camera: int, points: np.ndarray, width: int
                ) -> tuple[np.ndarray, np.ndarray]:
        """The pixels (flat indices) of the polyline through ``points`` and its depth at
        each: each segment clipped to the near plane (a segment passing behind the
        camera keeps its part in front, as OpenGL clips it) and to the frame."""
        local = self._local(data, camera, points)
        a, b = local[:-1], local[1:]
        near = self._near * (1.0 + 1e-6)
        za, zb = -a[:, 2], -b[:, 2]
        front = np.isfinite(local).all(axis=1)
        keep = ((za > near) | (zb > near)) & front[:-1] & front[1:]
        a, b, za, zb = a[keep], b[keep], za[keep], zb[keep]
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = np.where(za < near, (near - za) / (zb - za), 0.0)
            tb = np.where(zb < near, (near - zb) / (za - zb), 0.0)
        a, b = a + ta[:, None] * (b - a), b + tb[:, None] * (a - b)
        (uva, da), (uvb, db) = self._image(camera, a), self._image(camera, b)
        uva, uvb, da, db = _clip_to_frame(uva, uvb, da, db, self.width, self.height, width)
        rows, cols, at = _stroke(uva, uvb, da, db, width, self.width, self.height)
        pixel = rows * self.width + cols
        pixel, first = np.unique(pixel, return_index=True)  # samples overlap
        return pixel, at[first]


@dataclass
class Line:
    """A polyline on the floor: world ``points`` (n, 3), colour ``rgba``, ``width`` in
    pixels. With a ``key``, its first ``stable`` points are the same from frame to frame
    (a fixed path, a trail's settled vertices): their pixels are kept while the camera
    stays where it was."""

    points: np.ndarray
    rgba: np.ndarray
    width: float
    key: str | None = None
    stable: int = 0


@dataclass
class _Stroked:
    """The pixels of a line's stable points, as seen from ``view``."""

    view: bytes
    width: int
    done: int = 0  # points stroked
    pixel: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    at: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def add(self, pixel: np.ndarray, at: np.ndarray) -> None:
        self.pixel = np.concatenate([self.pixel, pixel])
        self.at = np.concatenate([self.at, at])


def _clip_to_frame(a: np.ndarray, b: np.ndarray, da: np.ndarray, db: np.ndarray,
                   w: int, h: int, margin: int) -> tuple[np.ndarray, ...]:
    """Segments from pixel ``a`` to ``b`` (depths ``da``, ``db``) cut to the frame and
    ``margin`` pixels around it (Liang-Barsky), the depths at the cuts perspective-correct;
    segments wholly outside left out."""
    d = b - a
    t0, t1 = np.zeros(len(a)), np.ones(len(a))
    for axis, lo, hi in ((0, -margin, w + margin), (1, -margin, h + margin)):
        for p, q in ((-d[:, axis], a[:, axis] - lo), (d[:, axis], hi - a[:, axis])):
            with np.errstate(divide="ignore", invalid="ignore"):
                r = q / p
            parallel = p == 0.0
            t0 = np.where(~parallel & (p < 0.0), np.maximum(t0, r), t0)
            t1 = np.where(~parallel & (p > 0.0), np.minimum(t1, r), t1)
            t1 = np.where(parallel & (q < 0.0), -1.0, t1)  # parallel and outside
    ok = t0 <= t1
    a, d, da, db, t0, t1 = a[ok], d[ok], da[ok], db[ok], t0[ok], t1[ok]

    def depth_at(t: np.ndarray) -> np.ndarray:
        return 1.0 / ((1.0 - t) / da + t / db)

    return (a + t0[:, None] * d, a + t1[:, None] * d, depth_at(t0), depth_at(t1))


def _stroke(a: np.ndarray, b: np.ndarray, da: np.ndarray, db: np.ndarray, width: int,
            w: int, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixels (rows, columns) the segments from ``a`` to ``b`` (pixels, depths ``da``
    and ``db`` in front of the camera) cover, ``width`` pixels wide, and the line's depth
    at each."""
    if not len(a):
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    # one sample per pixel along the major axis (a DDA), and the widening across it, as
    # OpenGL draws an aliased wide line
    d = b - a
    x_major = np.abs(d[:, 0]) >= np.abs(d[:, 1])
    n = np.ceil(np.where(x_major, np.abs(d[:, 0]), np.abs(d[:, 1]))).astype(int) + 1
    seg = np.repeat(np.arange(len(a)), n)
    start = np.cumsum(n) - n
    s = (np.arange(len(seg)) - start[seg]) / np.maximum(n - 1, 1)[seg]
    p = a[seg] + s[:, None] * d[seg]
    z = 1.0 / ((1.0 - s) / da[seg] + s / db[seg])  # perspective-correct along the line
    offsets = np.arange(width) - (width - 1) / 2.0
    across = np.where(x_major[seg], 1, 0)[:, None] * offsets  # rows for x-major
    cols = np.floor(p[:, 0, None] + (offsets - across)).astype(int).ravel()
    rows = np.floor(p[:, 1, None] + across).astype(int).ravel()
    z = np.repeat(z, width)
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    return rows[inside], cols[inside], z[inside]


class DepthRenderer(mujoco.Renderer):
    """``mujoco.Renderer`` that reads the depth buffer with the colours, in one pass."""

    def render_with_depth(self) -> tuple[np.ndarray, np.ndarray]:
        """The frame's colours (height, width, 3; top row first) and its raw depth buffer
        (height, width; bottom row first, 0 at the far plane)."""
        if self._gl_context:
            self._gl_context.make_current()
        rgb = np.empty((self._height, self._width, 3), dtype=np.uint8)
        depth = np.empty((self._height, self._width), dtype=np.float32)
        mujoco.mjr_render(self._rect, self._scene, self._mjr_context)
        mujoco.mjr_readPixels(rgb, depth, self._rect, self._mjr_context)
        return np.ascontiguousarray(rgb[::-1]), depth
