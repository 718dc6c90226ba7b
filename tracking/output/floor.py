"""The floor of a video, drawn without a texture.

The world's floor (``models/scene.xml``) is a checker texture. On a CPU (Mesa's llvmpipe)
sampling it cost 45 % of a bare frame: 14.7 against 8.3 ms at 640x480 on one thread,
measured. A video renders a copy of the world whose floor is a plain colour, and draws
the checker's darker squares over it as flat decoration quads, one per square, for about
0.5 ms. The frame looks the same: the squares are the texture's (1 m, same phase), and
the colours are those the textured floor shows. 99 % of a top view's pixels are within 8
levels of the textured frame's (the texture's thin edge marks are left out).

The top camera only: the lighting saturates on the texture and shows its colours from
any view, but a plain surface's shade changes with the angle of the light it faces (12 %
darker in the overview camera), so the other cameras keep the texture. The world used by
the physics and by other renderers keeps its texture too.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from tracking.plants._mujoco import mujoco
from tracking.plants.world import FLOOR_GEOM

# Material colours that show as the checker texture's two colours (rgb1, rgb2 of
# models/scene.xml) under the arena's lights in the top view: a matt surface facing up
# there shows 1.45x its colour, where the texture saturates the lighting and shows as
# itself (measured on rendered frames).
_LIGHT = (0.5625, 0.576, 0.592, 1.0)
_DARK = np.array([0.506, 0.519, 0.535, 1.0], dtype=np.float32)
SQUARE = 1.0  # [m], the texture's squares in the world
_SQUARE_Z = 0.0005  # [m] the dark squares sit this far above the floor
# Beyond this many dark squares (an arena larger than 14 m square) the floor keeps its
# texture: as many quads would cost more than the texture.
_MAX_SQUARES = 100


class PlainFloor:
    """A copy of ``model`` to render, its floor untextured, and the checker's dark squares
    to draw on each frame (:meth:`draw`), for the top camera (``top_view``). Any other
    view, a model without a textured floor or too large a floor is rendered as it is
    (``self.model`` is then ``model`` itself)."""

    def __init__(self, model: mujoco.MjModel, top_view: bool):
        self.model = model
        self.squares = np.zeros((0, 4))
        if not top_view:
            return
        try:
            geom = model.geom(FLOOR_GEOM)
        except KeyError:
            return
        mat = int(model.geom_matid[geom.id])
        if mat < 0 or int(model.mat_texid[mat].max()) < 0:
            return
        centre, half = model.geom_pos[geom.id][:2], model.geom_size[geom.id][:2]
        squares = _dark_squares(centre, half)
        if len(squares) > _MAX_SQUARES:
            return
        self.model = copy.copy(model)
        self.model.mat_texid[mat] = -1
        self.model.mat_rgba[mat] = _LIGHT
        self.model.mat_specular[mat] = 0.0
        self.squares = squares

    def draw(self, scene: mujoco.MjvScene) -> None:
        """Add the dark squares to ``scene`` (while it has room)."""
        eye = np.eye(3).ravel()
        for x, y, hx, hy in self.squares:
            if scene.ngeom >= scene.maxgeom:
                return
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_PLANE, np.array([hx, hy, SQUARE]),
                                np.array([x, y, _SQUARE_Z]), eye, _DARK)
            geom.specular, geom.shininess = 0.0, 0.0
            geom.category = mujoco.mjtCatBit.mjCAT_DECOR
            scene.ngeom += 1


def _dark_squares(centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The checker's dark squares (n, 4): centre x, y and half-sizes, on a floor plane at
    ``centre`` with half-sizes ``half``. Squares of ``SQUARE`` on the world's grid, dark
    where floor(x) + floor(y) is even, clipped to the plane."""
    lo, hi = centre - half, centre + half
    xs = np.arange(math.floor(lo[0] / SQUARE), math.ceil(hi[0] / SQUARE))
    ys = np.arange(math.floor(lo[1] / SQUARE), math.ceil(hi[1] / SQUARE))
    i, j = np.meshgrid(xs, ys, indexing="ij")
    dark = (i + j) % 2 == 0
    a = np.column_stack([i[dark], j[dark]]) * SQUARE
    a0, a1 = np.maximum(a, lo), np.minimum(a + SQUARE, hi)
    return np.column_stack([(a0 + a1) / 2, (a1 - a0) / 2])
