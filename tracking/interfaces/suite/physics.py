"""The physics of the ``diffdrive`` domain: the scenario's world dressed in dm_control's
common look, compiled once per scenario, and :class:`Physics`, a view of the one MuJoCo plant
(:class:`tracking.plants.mujoco_plant.MujocoPlant`) with named accessors for the robot and
its arena. The task on it is :mod:`tracking.interfaces.suite.task`; the domain, its tasks
and their observations are documented in :mod:`tracking.interfaces.suite.diffdrive`."""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET

import numpy as np

from tracking.plants._mujoco import GLError, gl_help  # chooses MUJOCO_GL before dm_control reads it

try:
    from dm_control import mujoco
except ImportError as _exc:
    if _exc.name is not None:  # a missing module, not dm_control's GL backend failing
        raise
    raise GLError(gl_help(f"dm_control: {_exc}")) from None

from dm_control.mujoco.wrapper import MjModel
from dm_control.suite import common

from tracking.plants._mujoco import mujoco as mj
from tracking.plants.mujoco_plant import MujocoPlant, substeps_of
from tracking.plants.wheels import WheelGeometry
from tracking.plants.world import build_spec
from tracking.problem.scenario import ArenaConfig, Scenario

# dm_control's conventions: the robot's body in material ``self``, its heading marker in
# ``effector`` (the reward colours both, and ``target``, with visualize_reward=True).
ROBOT_MATERIALS = {"chassis_visual": "self", "deck_visual": "decoration",
                   "heading_visual": "effector"}


def dress(spec: mj.MjSpec) -> mj.MjSpec:
    """Give a world of :func:`tracking.plants.world.build_spec` dm_control's common look: its
    textures and materials (``grid``, ``self``, ``self_default``, ``self_highlight``,
    ``effector``, ``target``, …; a name the scene already has takes dm_control's values),
    its skybox and visual settings, and the robot's visual geoms in ``ROBOT_MATERIALS``."""
    for key in ("./common/materials.xml", "./common/skybox.xml"):
        for el in ET.fromstring(common.ASSETS[key]).find("asset"):
            _asset(spec, el)
    visual = ET.fromstring(common.ASSETS["./common/visual.xml"]).find("visual")
    light = visual.find("headlight")
    for attr in ("ambient", "diffuse", "specular"):
        setattr(spec.visual.headlight, attr, _floats(light.get(attr)))
    spec.visual.map.znear = float(visual.find("map").get("znear"))
    spec.visual.quality.shadowsize = int(visual.find("quality").get("shadowsize"))
    for geom, material in ROBOT_MATERIALS.items():
        spec.geom(geom).material = material
    return spec


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def _asset(spec: mj.MjSpec, el: ET.Element) -> None:
    name = el.get("name")
    if el.tag == "texture":
        tex = spec.texture(name) or spec.add_texture(name=name)
        tex.type = getattr(mj.mjtTexture, f"mjTEXTURE_{el.get('type').upper()}")
        tex.builtin = getattr(mj.mjtBuiltin, f"mjBUILTIN_{el.get('builtin').upper()}")
        tex.rgb1, tex.rgb2 = _floats(el.get("rgb1")), _floats(el.get("rgb2"))
        tex.width, tex.height = int(el.get("width")), int(el.get("height"))
        if el.get("mark"):
            tex.mark = getattr(mj.mjtMark, f"mjMARK_{el.get('mark').upper()}")
            tex.markrgb = _floats(el.get("markrgb"))
    elif el.tag == "material":
        mat = spec.material(name) or spec.add_material(name=name)
        mat.rgba = _floats(el.get("rgba", "1 1 1 1"))
        if el.get("texture"):
            mat.textures[int(mj.mjtTextureRole.mjTEXROLE_RGB)] = el.get("texture")
            mat.texrepeat = _floats(el.get("texrepeat", "1 1"))
            mat.texuniform = el.get("texuniform") == "true"
        mat.reflectance = float(el.get("reflectance", "0"))


_WORLDS: dict[tuple[str, str], mj.MjModel] = {}  # compiled worlds by scenario, kept a few
_WORLDS_KEPT = 16


def _compiled_world(scenario: Scenario) -> mj.MjModel:
    """A new copy of the scenario's dressed world, compiled once per scenario (compiling,
    the skybox's texture above all, is most of an environment's making)."""
    key = (scenario.name, scenario.fingerprint())
    model = _WORLDS.get(key)
    if model is None:
        if len(_WORLDS) >= _WORLDS_KEPT:
            _WORLDS.pop(next(iter(_WORLDS)))
        model = _WORLDS[key] = dress(build_spec(scenario)).compile()
    return copy.copy(model)


class Physics(mujoco.Physics):
    """Physics of the ``diffdrive`` domain: a view of the MuJoCo plant (:meth:`plant`, a
    :class:`tracking.plants.mujoco_plant.MujocoPlant` on this physics' model and data) with named
    accessors for the robot and its arena. ``step`` is the plant's
    :meth:`~tracking.plants.mujoco_plant.MujocoPlant.advance`, so the Environment's ``legacy_step``
    has no effect here; ``after_substep`` (None or a callable taking the physics) is called
    after each physics step, for videos of the motion between control steps."""

    after_substep = None

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Physics:
        """The scenario's world (:func:`tracking.plants.world.build_spec`, :func:`dress`), compiled
        once and wrapped as it is: no XML round trip, no second copy of the model."""
        physics = cls.from_model(MjModel(_compiled_world(scenario)))
        physics._dt = scenario.dt
        return physics

    def _make_rendering_contexts(self):
        """dm_control's GL context, a failure to make one being the one-line GL error."""
        try:
            return super()._make_rendering_contexts()
        except Exception as exc:  # EGL/OSMesa failures surface as many exception types
            raise GLError(gl_help(f"{type(exc).__name__}: {exc}")) from None

    def plant(self) -> MujocoPlant:
        """The plant on this physics' model and data (rebuilt if either was replaced)."""
        model, data = self.model.ptr, self.data.ptr
        plant = getattr(self, "_plant_cache", None)
        if plant is None or plant.model is not model or plant.data is not data:
            dt = getattr(self, "_dt", None)
            substeps = None if dt is None else substeps_of(dt, float(model.opt.timestep),
                                                           "time.dt")
            plant = MujocoPlant(model, data, substeps)
            self._plant_cache = plant
        return plant

    @property
    def contact_substeps(self) -> int:
        """Physics states of the last control step in contact with the arena."""
        return self.plant().contact_substeps

    def step(self, nstep: int = 1) -> None:
        """Advance ``nstep`` physics steps with the control held
        (:meth:`MujocoPlant.advance`); the task's ``after_step`` ends the control step."""
        plant = self.plant()
        plant.after_substep = (None if self.after_substep is None
                               else (lambda: self.after_substep(self)))
        with self.check_invalid_state():
            plant.advance(nstep)

    # ------------------------------------------------------------------ the robot

    def pose(self) -> np.ndarray:
        """(x [m], y [m], θ [rad]) of the chassis frame (mid-axle), θ wrapped to [-π, π)."""
        return self.plant().pose()

    def set_pose(self, pose) -> None:
        """Put the chassis at (x, y, θ), on the floor (the model's rest height), at rest.
        Call inside ``reset_context()``, or call ``forward()`` after."""
        self.plant().set_pose(pose)

    def twist(self) -> np.ndarray:
        """Measured body twist: forward speed [m/s] and yaw rate [rad/s] of the chassis."""
        return self.plant().twist()

    def wheel_speeds(self) -> np.ndarray:
        """Measured (left, right) wheel speeds [rad/s]."""
        return self.plant().wheel_speeds()

    def wheels(self) -> WheelGeometry:
        """The wheel-speed mapper read from this model (radius, track, motor ranges)."""
        return self.plant().wheels

    def set_twist(self, v: float, w: float) -> None:
        """Command body twist (v [m/s], ω [rad/s]): the wheel speeds of the mapper, scaled
        into the motors' range with the curvature kept."""
        self.plant().command((v, w))

    def inject_pose_noise(self, w: np.ndarray) -> None:
        """Move the chassis by the noise (Δx, Δy, Δθ), as the plant does."""
        self.plant().inject(w)
        self.forward()

    def footprint_radius(self) -> float:
        """Radius [m] of the robot's bumper about the tracked point."""
        return self.plant().footprint_radius

    # ------------------------------------------------------------------ the arena

    def arena(self) -> ArenaConfig:
        """The arena as this model has it: the obstacle cylinders' centres and radii and
        the walls' inner faces, read from the compiled geoms."""
        return self.plant().arena

    def clearances(self, radius: float = 0.0) -> np.ndarray:
        """Signed clearance [m] of the tracked point, less ``radius``, to each obstacle,
        then to the walls xmin, xmax, ymin, ymax (negative: inside)."""
        return self.arena().clearances(self.pose()[:2], radius)

    def clearance(self, radius: float = 0.0) -> float:
        """The smallest of :meth:`clearances` [m]."""
        return float(self.clearances(radius).min())

    def obstacle_vectors(self, position=None) -> np.ndarray:
        """(n_obstacles, 2): world-frame vectors [m] from the tracked point (or
        ``position``) to the nearest point of each obstacle's rim."""
        plant = self.plant()
        p = plant.pose()[:2] if position is None else position
        obstacles = plant.obstacles
        to_centre = obstacles[:, :2] - p
        dist = np.sqrt(np.einsum("ij,ij->i", to_centre, to_centre))[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(dist > 0, (dist - obstacles[:, 2:3]) / dist, 0.0)
        return to_centre * scale

    def wall_vectors(self, position=None) -> np.ndarray:
        """(4, 2): world-frame vectors [m] from the tracked point (or ``position``) to the
        nearest point of the walls at xmin, xmax, ymin, ymax."""
        plant = self.plant()
        x, y = plant.pose()[:2] if position is None else position
        xmin, xmax, ymin, ymax = plant.arena.bounds
        return np.array([[xmin - x, 0.0], [xmax - x, 0.0], [0.0, ymin - y], [0.0, ymax - y]])


__all__ = ["Physics", "ROBOT_MATERIALS", "dress"]
