"""The MuJoCo world of a scenario: the robot and arena models of ``models/`` plus the
scenario's walls and obstacles, built with ``mujoco.MjSpec``.

Every circle of ``arena.obstacles`` becomes a cylinder geom ``obstacle_<i>`` (i from 1) of
that centre and radius; the bounds become four box walls ``wall_xmin`` ... ``wall_ymax``
whose inner faces lie on the bounds. The floor and the top camera are sized to the bounds.
The simulator, the renderer and the dm_control suite all build their world here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracking.plants._mujoco import mujoco
from tracking.problem.scenario import Scenario


def _models_dir() -> Path:
    """``models/`` of the source tree, or ``tracking/models`` of an installed wheel."""
    here = Path(__file__).resolve().parents[1]  # tracking/
    for d in (here.parent / "models", here / "models"):
        if (d / "scene.xml").is_file():
            return d
    raise FileNotFoundError(f"the MJCF models (scene.xml) are missing next to {here}")


MODELS_DIR = _models_dir()
SCENE_XML = MODELS_DIR / "scene.xml"

# Names in models/diffdrive.xml the code relies on.
BASE_BODY = "base"
BASE_JOINT = "base"
WHEEL_BODIES = ("left_wheel", "right_wheel")
WHEEL_JOINTS = ("left_wheel", "right_wheel")
WHEEL_COLLIDERS = ("left_wheel_collision", "right_wheel_collision")
MOTORS = ("left_motor", "right_motor")
FLOOR_GEOM = "floor"
# The floor plane is drawn as squares this size [m] (its third size: rendering only, no
# physics). At 0.05 m an offscreen frame took 15 ms on a CPU (Mesa), at 1 m 7 ms, with
# the same pixels under the scene's directional lights (measured; the video's main cost).
FLOOR_QUAD = 1.0
TOP_CAMERA = "top"
OVERVIEW_CAMERA = "overview"
FOLLOW_CAMERA = "follow"

WALL_THICKNESS = 0.5  # [m]: thick, so that no noise jump can carry the robot through
WALL_HEIGHT = 0.2  # [m]
OBSTACLE_HEIGHT = 0.3  # [m]
# Walls and obstacles reach this far below the floor [m]: a robot pushed into one (by the
# injected noise) then always meets a side face, never the bottom face that would press
# its wheels down through the floor.
BURIED_DEPTH = 0.2
COLLISION_GROUP = 3  # Menagerie habit: collision geoms in group 3, visual ones in group 2
# Collision bit of walls and obstacles (their contype): a robot geom with this bit in its
# conaffinity touches them (the bumper); the floor has bit 1.
ARENA_CONTACT_BIT = 2


def obstacle_name(i: int) -> str:
    """Geom name of the scenario's obstacle ``i`` (0-based index into arena.obstacles)."""
    return f"obstacle_{i + 1}"


WALL_NAMES = ("wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")


def yaw_quat(theta: float) -> list[float]:
    """The unit quaternion (w, x, y, z) of a rotation by ``theta`` about the world z axis."""
    return [math.cos(theta / 2.0), 0.0, 0.0, math.sin(theta / 2.0)]


def build_spec(scenario: Scenario, scene_xml: str | Path = SCENE_XML) -> mujoco.MjSpec:
    """The scene of ``scene_xml`` with the scenario's walls and obstacles added, the robot
    placed at the scenario's start (its ``qpos0``), the floor and cameras framed on the
    arena. Not compiled: callers may add more (a dm_control task, decorations)."""
    spec = mujoco.MjSpec.from_file(str(scene_xml))
    spec.modelname = f"diffdrive in {scenario.name}"
    xmin, xmax, ymin, ymax = scenario.arena.bounds
    cx, cy = (xmin + xmax) / 2.0, (ymin + ymax) / 2.0
    hx, hy = (xmax - xmin) / 2.0, (ymax - ymin) / 2.0
    world = spec.worldbody

    t = WALL_THICKNESS / 2.0
    h, z = (WALL_HEIGHT + BURIED_DEPTH) / 2.0, (WALL_HEIGHT - BURIED_DEPTH) / 2.0
    wall = spec.find_default("wall")
    walls = {
        "wall_xmin": ([xmin - t, cy, z], [t, hy + 2 * t, h]),
        "wall_xmax": ([xmax + t, cy, z], [t, hy + 2 * t, h]),
        "wall_ymin": ([cx, ymin - t, z], [hx, t, h]),
        "wall_ymax": ([cx, ymax + t, z], [hx, t, h]),
    }
    for name, (pos, size) in walls.items():
        world.add_geom(wall, name=name, pos=pos, size=size)

    obstacle = spec.find_default("obstacle")
    for i, (ox, oy, r) in enumerate(scenario.arena.obstacles):
        world.add_geom(obstacle, name=obstacle_name(i),
                       pos=[ox, oy, (OBSTACLE_HEIGHT - BURIED_DEPTH) / 2.0],
                       size=[r, (OBSTACLE_HEIGHT + BURIED_DEPTH) / 2.0, 0.0])

    floor = spec.geom(FLOOR_GEOM)
    floor.pos = [cx, cy, 0.0]
    floor.size = [hx + 1.0, hy + 1.0, FLOOR_QUAD]

    # Top camera: looking straight down, the bounds (plus a margin) fill a 4:3 frame.
    top = spec.camera(TOP_CAMERA)
    half_fov = math.radians(top.fovy) / 2.0
    margin = 0.25
    height = max(hy + margin, (hx + margin) / (4.0 / 3.0)) / math.tan(half_fov)
    top.pos = [cx, cy, height]
    overview = spec.camera(OVERVIEW_CAMERA)
    reach = max(hx, hy)
    overview.pos = [cx, cy - 2.1 * reach, 2.0 * reach]

    spec.stat.center = [cx, cy, 0.0]
    spec.stat.extent = 2.0 * max(hx, hy)

    base = spec.body(BASE_BODY)
    x0, y0, th0 = scenario.robot.start
    base.pos = [x0, y0, base.pos[2]]
    base.quat = yaw_quat(th0)
    return spec


def build_model(scenario: Scenario, scene_xml: str | Path = SCENE_XML) -> mujoco.MjModel:
    """The compiled world of ``scenario`` (see :func:`build_spec`)."""
    return build_spec(scenario, scene_xml).compile()


def _subtree_bodies(model: mujoco.MjModel, root: int) -> list[int]:
    return [b for b in range(model.nbody) if _is_descendant(model, b, root)]


def _is_descendant(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(model.body_parentid[body])
    return root == 0


def robot_collision_geoms(model: mujoco.MjModel) -> list[int]:
    """Every geom under body ``base`` that collides with something."""
    bodies = set(_subtree_bodies(model, model.body(BASE_BODY).id))
    return [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bodies
            and (model.geom_contype[g] or model.geom_conaffinity[g])]


@dataclass(frozen=True)
class WorldGeoms:
    """Geom ids of a compiled world, for contact classification."""

    robot: np.ndarray  # collision geoms of the robot (every geom under `base` that collides)
    obstacles: np.ndarray  # one per arena obstacle, in scenario order
    walls: np.ndarray  # wall_xmin, wall_xmax, wall_ymin, wall_ymax

    @classmethod
    def of(cls, model: mujoco.MjModel) -> WorldGeoms:
        robot = robot_collision_geoms(model)
        obstacles, i = [], 0
        while (gid := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, obstacle_name(i))) >= 0:
            obstacles.append(gid)
            i += 1
        walls = [model.geom(n).id for n in WALL_NAMES]
        return cls(np.array(robot, dtype=int), np.array(obstacles, dtype=int),
                   np.array(walls, dtype=int))

    def obstacle_mask(self, model: mujoco.MjModel) -> np.ndarray:
        """Boolean per geom: True for obstacle and wall geoms."""
        mask = np.zeros(model.ngeom, dtype=bool)
        mask[self.obstacles] = True
        mask[self.walls] = True
        return mask


def footprint_radius(model: mujoco.MjModel) -> float:
    """The robot's footprint radius [m]: the radius, in the ground plane, of the smallest
    circle about the ``base`` frame origin (the tracked point, mid-axle) that holds every
    robot geom that can touch walls and obstacles (``ARENA_CONTACT_BIT`` in its
    conaffinity: the bumper), read from the compiled model at its rest pose.

    Use it as ``robot.radius`` of a scenario to make clearance figures account for the
    chassis (the report's robot is a point, radius 0)."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    base = model.body(BASE_BODY).id
    origin = data.xpos[base]
    to_base = data.xmat[base].reshape(3, 3).T
    radius = 0.0
    for g in robot_collision_geoms(model):
        if not model.geom_conaffinity[g] & ARENA_CONTACT_BIT:
            continue
        centre = to_base @ (data.geom_xpos[g] - origin)
        rot = to_base @ data.geom_xmat[g].reshape(3, 3)
        size = model.geom_size[g]
        kind = model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            reach = np.linalg.norm(centre[:2]) + size[0]
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1)
            corners = centre[:, None] + rot @ (signs * size[:, None])
            reach = np.linalg.norm(corners[:2], axis=0).max()
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE or kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            axis = rot[:, 2] * size[1]
            ends = [centre + axis, centre - axis]
            # A disc of radius r around an end, tilted: its ground-plane reach is at most r.
            reach = max(np.linalg.norm(e[:2]) for e in ends) + size[0]
        else:  # any other shape: its bounding sphere
            reach = np.linalg.norm(centre[:2]) + model.geom_rbound[g]
        radius = max(radius, float(reach))
    return radius
