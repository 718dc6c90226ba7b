"""The MuJoCo plant's prediction model (:class:`~tracking.plants.actuated.ActuatedUnicycle`),
identified from its compiled MJCF.

The plant (:class:`~tracking.plants.mujoco_plant.MujocoPlant`, on an open floor, noise off)
is driven open loop; no controller is involved. Seven numbers are fitted by
``scipy.optimize.least_squares`` to its one-step poses: J_σ, J_δ, τ_max, k_v, g_v, g_ω,
g_ωv (k_v and τ_max start at the MJCF's servo gain and torque limit; the fitted values
absorb the contact and the integrator).

The data (:class:`Recipe`): three episodes of :func:`excitation`, which covers the control
box with steps to its corners, reversals of ω and v, ramps, holds and random commands (two
fitted, one held out), and the command sequences of closed-loop CEC runs, recorded once
(``scripts/record_cec_commands.py``, at the default scenario's control period, on this
floor) and shipped in ``tracking/plants/data/cec_commands.csv``: replayed open loop, noise
off, they give the plant exactly the transitions the closed loop saw. The ``train`` run is
fitted, the ``check`` run is the held-out closed-loop check, the ``benchmark`` run is
:func:`model_benchmark`'s. Replayed under another control box, the commands are clipped
to it.

The result is cached under ``$XDG_CACHE_HOME/tracking/identified`` by its fingerprint
(:func:`plant_fingerprint`): the compiled identification world (its MJB bytes, the physics
timestep set), the control period, the control box, the recipe (its version, RK4 substeps,
excitation length and seed) and the recorded commands. So it is refitted only when one of
them changes, and no one has to run ``tracking identify`` before a run.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import logging
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tracking.core.errors import UserError
from tracking.core.files import atomic_output
from tracking.plants._mujoco import mujoco
from tracking.plants.actuated import PARAM_NAMES, SUBSTEPS, ActuatedUnicycle
from tracking.plants.mujoco_plant import MujocoPlant, plant_scenario
from tracking.plants.prediction import ArcModel, EulerModel, PlantModel
from tracking.plants.world import SCENE_XML
from tracking.problem.dynamics import wrap_angle
from tracking.problem.scenario import Scenario, load_scenario

FORMAT = "tracking-identified-model/1"
# Bump when the recipe's code changes (the excitation, the data split, the fit, the model):
# every cached fit is then refitted on first use.
RECIPE_VERSION = 2
# Identification world: the robot on an open floor (no walls within reach, no obstacles).
ID_OVERRIDES = {"arena.bounds": [-500.0, 500.0, -500.0, 500.0], "arena.obstacles": [],
                "noise.sigma": [0.0, 0.0, 0.0]}
COMMANDS_CSV = Path(__file__).resolve().parent / "data" / "cec_commands.csv"


@dataclass(frozen=True)
class Recipe:
    """How a fit is made; all of it is in the fingerprint."""

    version: int = RECIPE_VERSION  # the recipe's code (see RECIPE_VERSION)
    substeps: int = SUBSTEPS  # the model's RK4 steps per period
    steps: int = 900  # excitation steps: three episodes, two fitted, one held out
    seed: int = 0  # the excitation's random stream


RECIPE = Recipe()


# ---------------------------------------------------------------------- data


@dataclass
class Transitions:
    """One-step data of the plant: poses x_k, commands u_k, previous commands u_{k-1},
    poses x_{k+1}; ``episode`` numbers the sequences (for T-step rollouts)."""

    x0: np.ndarray
    u: np.ndarray
    u_prev: np.ndarray
    x1: np.ndarray
    episode: np.ndarray

    def __len__(self) -> int:
        return len(self.u)

    def take(self, idx: np.ndarray) -> Transitions:
        return Transitions(self.x0[idx], self.u[idx], self.u_prev[idx], self.x1[idx],
                           self.episode[idx])

    @staticmethod
    def concat(parts: list[Transitions]) -> Transitions:
        return Transitions(*(np.concatenate([getattr(p, f) for p in parts])
                             for f in ("x0", "u", "u_prev", "x1", "episode")))


def excitation(rng: np.random.Generator, steps: int, u_min, u_max) -> np.ndarray:
    """A rich command sequence over the control box: segments of steps to the box's
    corners and edges, reversals of ω and of v, ramps, holds and uniform random commands."""
    lo, hi = np.asarray(u_min, float), np.asarray(u_max, float)
    out: list[np.ndarray] = []
    while len(out) < steps:
        kind = rng.integers(5)
        n = int(rng.integers(3, 9))
        if kind == 0:  # corners and edge midpoints
            for _ in range(n):
                out.append(lo + (hi - lo) * rng.choice([0.0, 0.5, 1.0], 2))
        elif kind == 1:  # ω reversals at a fixed speed
            v = rng.uniform(lo[0], hi[0])
            for i in range(n):
                out.append(np.array([v, hi[1] if i % 2 else lo[1]]) * [1, rng.uniform(0.5, 1)])
        elif kind == 2:  # a ramp between two random commands
            a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
            for s in np.linspace(0, 1, n):
                out.append(a + s * (b - a))
        elif kind == 3:  # a hold
            out.extend([rng.uniform(lo, hi)] * n)
        else:
            out.extend(rng.uniform(lo, hi, (n, 2)))
    return np.clip(np.array(out[:steps]), lo, hi)


@functools.cache
def _commands() -> dict[str, np.ndarray]:
    sets: dict[str, list] = {}
    with open(COMMANDS_CSV, newline="") as fh:
        for row in csv.DictReader(fh):
            sets.setdefault(row["set"], []).append((float(row["v"]), float(row["w"])))
    return {name: np.array(rows) for name, rows in sets.items()}


def recorded_commands(name: str) -> np.ndarray:
    """The commands (K, 2) of the recorded closed-loop CEC run ``name`` (``train``,
    ``check`` or ``benchmark``; see the module docstring)."""
    return _commands()[name].copy()


@functools.cache
def commands_digest() -> str:
    """The hash of the recorded commands' file (part of every fingerprint)."""
    return hashlib.sha256(COMMANDS_CSV.read_bytes()).hexdigest()[:16]


def identification_scenario(scenario: Scenario | None = None) -> Scenario:
    """The open floor the plant is excited on: the default scenario's start, with
    ``scenario``'s control period and control box (the default's when None), no walls in
    reach, no obstacles, no noise."""
    overrides: dict[str, Any] = dict(ID_OVERRIDES)
    if scenario is not None:
        overrides.update({"time.dt": scenario.dt,
                          "robot.v_range": list(scenario.robot.v_range),
                          "robot.w_range": list(scenario.robot.w_range)})
    return plant_scenario(load_scenario("lissajous", overrides))


def identification_plant(scenario: Scenario | None = None, timestep: float | None = None,
                         scene_xml=None) -> tuple[MujocoPlant, Scenario]:
    """The plant on the identification floor for ``scenario``'s control period and box
    (:func:`identification_scenario`, returned too), physics step ``timestep``."""
    sc = identification_scenario(scenario)
    return MujocoPlant.build(sc, timestep, SCENE_XML if scene_xml is None else scene_xml), sc


def record(plant: MujocoPlant, commands: np.ndarray, episode: int) -> Transitions:
    """Drive ``plant`` open loop (reset first, noise off) with ``commands``, starting at
    rest; the one-step data."""
    plant.reset()
    xs, prevs, prev = [plant.pose()], [], np.zeros(2)
    for u in commands:
        prevs.append(prev)
        plant.step(u)
        xs.append(plant.pose())
        prev = u
    xs = np.array(xs)
    return Transitions(xs[:-1], np.array(commands, float), np.array(prevs), xs[1:],
                       np.full(len(commands), episode))


def replay(plant: MujocoPlant, scenario: Scenario, name: str, episode: int) -> Transitions:
    """The recorded closed-loop run ``name`` replayed open loop on ``plant``, its commands
    clipped to ``scenario``'s control box."""
    cmds = np.clip(recorded_commands(name), scenario.robot.u_min, scenario.robot.u_max)
    return record(plant, cmds, episode)


# ---------------------------------------------------------------------- fit and errors


def residuals(model: PlantModel, data: Transitions, dt: float) -> np.ndarray:
    """One-step errors (N, 3): predicted minus measured pose, heading wrapped."""
    pred = model.step(data.x0, data.u, data.u_prev, dt)
    e = pred - data.x1
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def geometry(plant: MujocoPlant) -> dict[str, float]:
    """What the fit reads from the compiled model: wheel radius, track width, the servo's
    torque limit and gain."""
    act = plant.model.actuator(0)
    return {"radius": plant.wheels.radius, "track": plant.wheels.track,
            "tau_max": float(max(abs(plant.model.actuator_forcerange[act.id]))),
            "k_v": float(plant.model.actuator_gainprm[act.id][0])}


def fit(data: Transitions, dt: float, geometry: dict[str, float],
        substeps: int = SUBSTEPS) -> ActuatedUnicycle:
    """Least-squares fit of the seven parameters to the one-step poses (position [m] and
    heading [rad] residuals weighted alike)."""
    from scipy.optimize import least_squares  # ~1 s to import; only a fit needs it

    base = dict(radius=geometry["radius"], track=geometry["track"], substeps=substeps)
    # inertia guess: the servo's time constant of about 50 ms at gain k_v
    x0 = np.array([0.05 * geometry["k_v"], 0.05 * geometry["k_v"], geometry["tau_max"],
                   geometry["k_v"], 1.0, 1.0, 0.0])
    scale = np.array([x0[0], x0[1], x0[2], x0[3], 0.1, 0.1, 0.1])
    lower = np.array([1e-5, 1e-5, 1e-3, 1e-3, 0.5, 0.5, -2.0])
    upper = np.array([1.0, 1.0, 100.0, 100.0, 1.5, 1.5, 2.0])

    def make(p):
        return ActuatedUnicycle(**base, **dict(zip(PARAM_NAMES, map(float, p), strict=True)))

    sol = least_squares(lambda p: residuals(make(p), data, dt).ravel(), x0, x_scale=scale,
                        bounds=(lower, upper))
    return make(sol.x)


def horizon_errors(model: PlantModel, data: Transitions, dt: float, T: int) -> np.ndarray:
    """T-step open-loop errors: from every pose of each episode that has T more steps, the
    model rolled forward with the commands that were applied, against the plant's pose T
    steps later; (M, 3), heading wrapped."""
    errs = []
    for ep in np.unique(data.episode):
        idx = np.flatnonzero(data.episode == ep)
        if len(idx) < T:
            continue
        starts = idx[: len(idx) - T + 1]
        x = data.x0[starts]
        for j in range(T):
            x = model.step(x, data.u[starts + j], data.u_prev[starts + j], dt)
        e = x - data.x1[starts + T - 1]
        e[:, 2] = wrap_angle(e[:, 2])
        errs.append(e)
    return np.concatenate(errs) if errs else np.zeros((0, 3))


def error_figures(model: PlantModel, data: Transitions, dt: float, T: int = 10) -> dict:
    """RMS one-step and T-step position [m] and heading [rad] errors, and the largest."""
    one = residuals(model, data, dt)
    hor = horizon_errors(model, data, dt, T)

    def rms(a):
        return float(np.sqrt(np.mean(a))) if a.size else float("nan")

    return {
        "one_step_position_rms_m": rms(np.sum(one[:, :2] ** 2, axis=1)),
        "one_step_heading_rms_rad": rms(one[:, 2] ** 2),
        "one_step_position_max_m": float(np.max(np.hypot(one[:, 0], one[:, 1]))),
        "one_step_heading_max_rad": float(np.max(np.abs(one[:, 2]))),
        "horizon_position_rms_m": rms(np.sum(hor[:, :2] ** 2, axis=1)),
        "horizon_heading_rms_rad": rms(hor[:, 2] ** 2),
        "horizon_steps": T, "transitions": len(data),
    }


# ---------------------------------------------------------------------- the whole job


@dataclass
class Identification:
    """An identified model with how it was obtained and how well it predicts."""

    model: ActuatedUnicycle
    fingerprint: str
    dt: float
    timestep: float
    held_out: dict = field(default_factory=dict)  # error_figures on held-out excitation
    closed_loop: dict = field(default_factory=dict)  # ... on the replayed `check` run
    train_transitions: int = 0
    recipe: dict = field(default_factory=dict)  # asdict(Recipe) of the fit
    control_box: dict = field(default_factory=dict)  # {"v_range": .., "w_range": ..}

    def to_json(self) -> dict:
        return {"format": FORMAT, "fingerprint": self.fingerprint, "dt": self.dt,
                "timestep": self.timestep, "control_box": self.control_box,
                "recipe": self.recipe, "model": self.model.params(),
                "held_out": self.held_out, "closed_loop": self.closed_loop,
                "train_transitions": self.train_transitions}

    @classmethod
    def from_json(cls, d: dict, where: str) -> Identification:
        try:
            if d.get("format") != FORMAT:
                raise ValueError(f"format {d.get('format')!r}, expected {FORMAT!r}")
            model = ActuatedUnicycle(**d["model"])
            vals = [getattr(model, n) for n in PARAM_NAMES]
            if not all(np.isfinite(vals)) or min(model.J_sigma, model.J_delta,
                                                  model.tau_max, model.k_v) <= 0:
                raise ValueError("parameters must be finite and positive")
            return cls(model=model, fingerprint=str(d["fingerprint"]), dt=float(d["dt"]),
                       timestep=float(d["timestep"]), held_out=dict(d.get("held_out", {})),
                       closed_loop=dict(d.get("closed_loop", {})),
                       train_transitions=int(d.get("train_transitions", 0)),
                       recipe=dict(d.get("recipe", {})),
                       control_box=dict(d.get("control_box", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: not an identified model file ({exc})") from None


def plant_fingerprint(scenario: Scenario | None = None, timestep: float | None = None,
                      scene_xml=None, recipe: Recipe = RECIPE) -> str:
    """The fingerprint of what an identified model depends on (see the module docstring).
    Compiling the world takes a few ms, so it is done once per set of inputs (the model
    files' bytes included): every MuJoCo run asks for its model."""
    key = _inputs_key(scenario, timestep, scene_xml, recipe)
    if key not in _FINGERPRINTS:
        plant, sc = identification_plant(scenario, timestep, scene_xml)
        _FINGERPRINTS[key] = _fingerprint_of(plant, sc, recipe)
    return _FINGERPRINTS[key]


_FINGERPRINTS: dict[tuple, str] = {}


def _inputs_key(scenario, timestep: float | None, scene_xml, recipe: Recipe) -> tuple:
    """What the compiled identification world and the fit are made of: the bytes of the
    MJCF files beside the scene (it includes the robot from there), MuJoCo's version, the
    physics timestep, the scenario's control period and control box, the recipe."""
    folder = Path(SCENE_XML if scene_xml is None else scene_xml).resolve().parent
    files = hashlib.sha256()
    for f in sorted(folder.glob("*.xml")):
        files.update(f.name.encode() + b"\0" + f.read_bytes())
    problem = None if scenario is None else (scenario.dt, tuple(scenario.robot.v_range),
                                             tuple(scenario.robot.w_range))
    return (str(folder), files.hexdigest(), mujoco.__version__, timestep, problem, recipe)


def _fingerprint_of(plant: MujocoPlant, scenario: Scenario, recipe: Recipe) -> str:
    buf = np.zeros(mujoco.mj_sizeModel(plant.model), dtype=np.uint8)
    mujoco.mj_saveModel(plant.model, None, buf)
    h = hashlib.sha256(buf.tobytes())
    h.update(json.dumps({
        "format": FORMAT, "dt": scenario.dt, "timestep": float(plant.model.opt.timestep),
        "v_range": list(scenario.robot.v_range), "w_range": list(scenario.robot.w_range),
        "recipe": asdict(recipe), "commands": commands_digest()}, sort_keys=True).encode())
    return h.hexdigest()[:20]


def identify(scenario: Scenario | None = None, timestep: float | None = None, scene_xml=None,
             recipe: Recipe = RECIPE) -> Identification:
    """Excite the plant open loop (noise off), fit the model on two episodes of excitation
    plus the replayed ``train`` run, report errors on the third episode and on the
    replayed ``check`` run."""
    plant, sc = identification_plant(scenario, timestep, scene_xml)
    dt = sc.dt
    rng = np.random.default_rng(recipe.seed)
    lo, hi = sc.robot.u_min, sc.robot.u_max
    episodes = [record(plant, excitation(rng, recipe.steps // 3, lo, hi), i) for i in range(3)]
    data = Transitions.concat([episodes[0], episodes[1], replay(plant, sc, "train", 3)])
    model = fit(data, dt, geometry(plant), recipe.substeps)
    return Identification(model=model, fingerprint=_fingerprint_of(plant, sc, recipe), dt=dt,
                          timestep=float(plant.model.opt.timestep),
                          held_out=error_figures(model, episodes[2], dt),
                          closed_loop=error_figures(model, replay(plant, sc, "check", 4), dt),
                          train_transitions=len(data), recipe=asdict(recipe),
                          control_box={"v_range": list(sc.robot.v_range),
                                       "w_range": list(sc.robot.w_range)})


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/tracking/identified``, or ``~/.cache/tracking/identified``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "tracking" / "identified"


_MEMO: dict[str, Identification] = {}


def identified(scenario: Scenario | None = None, timestep: float | None = None,
               scene_xml=None, cache: bool = True, quiet: bool = False) -> Identification:
    """The identification of the plant for ``scenario``'s robot, control period and box:
    from memory, else from the cache, else fitted now (a few seconds) and cached."""
    fp = plant_fingerprint(scenario, timestep, scene_xml)
    if fp in _MEMO:
        return _MEMO[fp]
    path = cache_dir() / f"{fp}.json"
    if cache and path.is_file():
        try:
            ident = Identification.from_json(json.loads(path.read_text()), str(path))
            if ident.fingerprint == fp:
                _MEMO[fp] = ident
                return ident
        except Exception as exc:  # a damaged cache entry is ours: say so and refit
            logging.getLogger("tracking").warning(
                f"identify: ignoring cached model {path}: {exc}")
    if not quiet:
        logging.getLogger("tracking").info(
            f"identify: fitting the MuJoCo plant's prediction model (once; cached in {path})")
    ident = identify(scenario, timestep, scene_xml)
    if cache:
        save(ident, path)
    _MEMO[fp] = ident
    return ident


def save(ident: Identification, path: str | Path) -> None:
    with atomic_output(path) as fh:
        json.dump(ident.to_json(), fh, indent=2, allow_nan=False)
        fh.write("\n")


def model_benchmark(scenario: Scenario | None = None, timestep: float | None = None,
                    seed: int = 7, steps: int = 600, T: int = 10) -> dict[str, dict[str, dict]]:
    """Prediction errors of the Euler step, the exact arc and the identified model against
    the MuJoCo plant, on fresh excitation (seed ``seed``, never used by a fit) and on the
    replayed ``benchmark`` closed-loop run: ``{data set: {model name: error_figures}}``."""
    ident = identified(scenario, timestep)
    plant, sc = identification_plant(scenario, timestep)
    rng = np.random.default_rng(seed)
    lo, hi = sc.robot.u_min, sc.robot.u_max
    sets = {
        "excitation": Transitions.concat([record(plant, excitation(rng, steps // 2, lo, hi), i)
                                          for i in range(2)]),
        "closed_loop": replay(plant, sc, "benchmark", 0),
    }
    models = {"euler": EulerModel(), "arc": ArcModel(), "identified": ident.model}
    return {name: {m: error_figures(model, data, sc.dt, T) for m, model in models.items()}
            for name, data in sets.items()}


__all__ = ["ActuatedUnicycle", "Identification", "RECIPE", "Recipe", "Transitions",
           "commands_digest", "error_figures", "excitation", "fit", "geometry",
           "horizon_errors", "identification_plant", "identification_scenario", "identified",
           "identify", "model_benchmark", "plant_fingerprint", "record", "recorded_commands",
           "replay", "residuals"]
