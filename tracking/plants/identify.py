"""The MuJoCo plant's prediction model, identified from its compiled MJCF.

The model (:class:`ActuatedUnicycle`) is the unicycle driven by two velocity-servoed wheels
whose speeds follow the command through a torque-limited response::

    σ = (ω_R + ω_L)/2,  δ = (ω_R − ω_L)/2         wheel speeds in modal form [rad/s]
    τ_i = τ_max · sat(k_v (c_i − ω_i) / τ_max)      servo torque, sat(z) = z / (1 + z⁴)^¼
    J_σ σ̇ = (τ_L + τ_R)/2,  J_δ δ̇ = (τ_R − τ_L)/2
    v = g_v r σ,   ω = (g_ω + g_ωv r σ) · 2rδ/b,    ṗ = v (cos θ, sin θ),  θ̇ = ω

with c = the commanded wheel speeds of (v, ω) (:mod:`tracking.plants.wheels`), r and b the wheel
radius and track width read from the compiled model. Over one control period it is
integrated by ``substeps`` RK4 steps, starting from the wheels at the previous command
(they reach a held command to within about 1 % in 0.5 s, so that command is the
actuators' state). Seven numbers are fitted by ``scipy.optimize.least_squares`` to the
one-step poses of the plant, noise off: J_σ, J_δ, τ_max, k_v, g_v, g_ω, g_ωv (k_v and
τ_max start at the MJCF's servo gain and torque limit; the fitted values absorb the contact
and the integrator).

The excitation (:func:`excitation`) covers the control box with steps to its corners,
reversals of ω and v, ramps, holds and random commands, plus the commands of a closed-loop
CEC run; the fit uses part of it and the rest is held out for the reported errors.

The result is cached under ``$XDG_CACHE_HOME/tracking/identified`` by the fingerprint of the
compiled robot (the MJB bytes of the identification world with the physics timestep), so
it is refitted only when the model files, MuJoCo or the timestep change; no one has to run
``tracking identify`` before a run.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tracking.plants.prediction import PlantModel
from tracking.problem.dynamics import _join, _lib, _split, wrap_angle

FORMAT = "tracking-identified-model/1"
SUBSTEPS = 5  # RK4 steps per control period
# Identification world: the robot on an open floor (no walls within reach, no obstacles).
ID_OVERRIDES = {"arena.bounds": [-500.0, 500.0, -500.0, 500.0], "arena.obstacles": [],
                "noise.sigma": [0.0, 0.0, 0.0]}
PARAM_NAMES = ("J_sigma", "J_delta", "tau_max", "k_v", "g_v", "g_w", "g_wv")


@dataclass(frozen=True)
class ActuatedUnicycle(PlantModel):
    """The identified model; see the module docstring for the equations."""

    radius: float  # wheel radius r [m]
    track: float  # track width b [m]
    J_sigma: float  # effective inertia of the common wheel mode [kg·m²]
    J_delta: float  # effective inertia of the differential mode [kg·m²]
    tau_max: float  # servo torque limit [N·m]
    k_v: float  # servo gain [N·m·s/rad]
    g_v: float = 1.0  # body speed per wheel speed (slip), v
    g_w: float = 1.0  # body yaw rate per wheel speed difference (slip), ω
    g_wv: float = 0.0  # change of that yaw gain with speed [s/m]
    substeps: int = SUBSTEPS  # RK4 steps per period (a fit is for its count)

    name = "identified"  # type: ignore[misc]
    uses_previous_command = True  # type: ignore[misc]
    swept = True  # type: ignore[misc]

    def params(self) -> dict[str, Any]:
        return asdict(self)

    # ------------------------------------------------------------------ dynamics

    def _rhs(self, px, py, th, s, d, cs, cd, m):
        r, b = self.radius, self.track
        eL = (cs - cd) - (s - d)
        eR = (cs + cd) - (s + d)
        zL = self.k_v * eL / self.tau_max
        zR = self.k_v * eR / self.tau_max
        tL = self.tau_max * zL / (1.0 + zL ** 4) ** 0.25
        tR = self.tau_max * zR / (1.0 + zR ** 4) ** 0.25
        v = self.g_v * r * s
        w = (self.g_w + self.g_wv * r * s) * 2.0 * r * d / b
        return (v * m.cos(th), v * m.sin(th), w, 0.5 * (tL + tR) / self.J_sigma,
                0.5 * (tR - tL) / self.J_delta)

    def path(self, x: Any, u: Any, u_prev: Any, dt: float, n: int) -> list:
        px, py, th = _split(x, 3)
        v, om = _split(u, 2)
        if u_prev is None:  # no history: the wheels at the command (a held command)
            u_prev = u
        vp, omp = _split(u_prev, 2)
        m = _lib(px, v, vp)
        r, b = self.radius, self.track
        cs, cd = v / r, om * b / (2.0 * r)
        st = [px, py, th, vp / r, omp * b / (2.0 * r)]
        per = max(1, math.ceil(self.substeps / n))
        h = dt / (per * n)
        out = []
        for _ in range(n):
            for _ in range(per):
                k1 = self._rhs(*st, cs, cd, m)
                k2 = self._rhs(*_axpy(st, 0.5 * h, k1), cs, cd, m)
                k3 = self._rhs(*_axpy(st, 0.5 * h, k2), cs, cd, m)
                k4 = self._rhs(*_axpy(st, h, k3), cs, cd, m)
                slope = [(q1 + 2 * q2 + 2 * q3 + q4) / 6.0
                         for q1, q2, q3, q4 in zip(k1, k2, k3, k4, strict=True)]
                st = _axpy(st, h, slope)
            out.append(_join(st[0], st[1], st[2]))
        return out

    def step(self, x: Any, u: Any, u_prev: Any, dt: float) -> Any:
        return self.path(x, u, u_prev, dt, 1)[-1]


def _axpy(x: list, a: float, y) -> list:
    """x + a·y, entry by entry (numpy or CasADi)."""
    return [xi + a * yi for xi, yi in zip(x, y, strict=True)]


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


def identification_scenario(scenario=None):
    """The open floor the plant is excited on: the default scenario's start, with
    ``scenario``'s control period and control box (the default's when None), no walls in
    reach, no obstacles, no noise."""
    from tracking.problem.scenario import load_scenario

    overrides: dict[str, Any] = dict(ID_OVERRIDES)
    if scenario is not None:
        overrides.update({"time.dt": scenario.dt,
                          "robot.v_range": list(scenario.robot.v_range),
                          "robot.w_range": list(scenario.robot.w_range)})
    return load_scenario("lissajous", overrides)


def _plant(scenario, scene_xml, timestep):
    from tracking.plants.mujoco_plant import plant_scenario
    from tracking.plants.mujoco_sim import MujocoOptions, MujocoSimulator
    from tracking.plants.world import SCENE_XML

    return MujocoSimulator(plant_scenario(scenario), noise=False,
                           options=MujocoOptions(timestep=timestep),
                           scene_xml=SCENE_XML if scene_xml is None else scene_xml)


def record(sim, commands: np.ndarray, episode: int) -> Transitions:
    """Drive ``sim`` (reset first, noise off) with ``commands``; the one-step data."""
    x = sim.reset(0)
    xs, prev = [x], np.zeros(2)
    prevs = []
    for u in commands:
        prevs.append(prev)
        xs.append(sim.step(u))
        prev = u
    xs = np.array(xs)
    return Transitions(xs[:-1], np.array(commands, float), np.array(prevs), xs[1:],
                       np.full(len(commands), episode))


def closed_loop(sim, controller_name: str, steps: int, seed: int, episode: int,
                options: dict | None = None) -> Transitions:
    """One-step data of a closed-loop run of a controller tracking the default scenario's
    reference on the plant ``sim`` (whose world is the open floor: the controller avoids
    obstacles that are not there, which only shapes its commands). It plans with the
    Euler step: any command shaping will do for excitation."""
    from tracking.controllers import make_controller
    from tracking.problem.scenario import load_scenario

    ref_sc = load_scenario("lissajous", {"time.dt": sim.scenario.dt})
    ctrl = make_controller(controller_name, options)
    ctrl.reset(ref_sc)
    xs, us, prevs = [sim.reset(seed)], [], []
    prev = np.zeros(2)
    for k in range(steps):
        u = np.asarray(ctrl.act(k, xs[-1]), float)
        prevs.append(prev)
        us.append(u)
        xs.append(sim.step(u))
        prev = u
    xs = np.array(xs)
    return Transitions(xs[:-1], np.array(us), np.array(prevs), xs[1:],
                       np.full(steps, episode))


# ---------------------------------------------------------------------- fit and errors


def residuals(model: PlantModel, data: Transitions, dt: float) -> np.ndarray:
    """One-step errors (N, 3): predicted minus measured pose, heading wrapped."""
    pred = model.step(data.x0, data.u, data.u_prev, dt)
    e = pred - data.x1
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def _geometry(sim) -> dict[str, float]:
    act = sim.model.actuator(0)
    return {"radius": sim.wheels.radius, "track": sim.wheels.track,
            "tau_max": float(max(abs(sim.model.actuator_forcerange[act.id]))),
            "k_v": float(sim.model.actuator_gainprm[act.id][0])}


def fit(data: Transitions, dt: float, geometry: dict[str, float],
        substeps: int = SUBSTEPS) -> ActuatedUnicycle:
    """Least-squares fit of the seven parameters to the one-step poses (position [m] and
    heading [rad] residuals weighted alike)."""
    from scipy.optimize import least_squares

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
    closed_loop: dict = field(default_factory=dict)  # ... on the held-out closed-loop run
    train_transitions: int = 0

    def to_json(self) -> dict:
        return {"format": FORMAT, "fingerprint": self.fingerprint, "dt": self.dt,
                "timestep": self.timestep, "model": self.model.params(),
                "held_out": self.held_out, "closed_loop": self.closed_loop,
                "train_transitions": self.train_transitions}

    @classmethod
    def from_json(cls, d: dict, where: str) -> Identification:
        from tracking.core.errors import UserError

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
                       train_transitions=int(d.get("train_transitions", 0)))
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: not an identified model file ({exc})") from None


def plant_fingerprint(scenario=None, timestep: float | None = None, scene_xml=None) -> str:
    """The hash of the compiled identification world (MJB bytes, physics timestep set) and
    the control period: what the identified model depends on. Compiling the world takes a
    few ms, so it is done once per set of inputs (the model files' bytes included): every
    MuJoCo run asks for its model."""
    key = _inputs_key(scenario, timestep, scene_xml)
    if key not in _FINGERPRINTS:
        sim = _plant(identification_scenario(scenario), scene_xml, timestep)
        _FINGERPRINTS[key] = _fingerprint_of(sim)
    return _FINGERPRINTS[key]


_FINGERPRINTS: dict[tuple, str] = {}


def _inputs_key(scenario, timestep: float | None, scene_xml) -> tuple:
    """What the compiled identification world is made of: the bytes of the MJCF files
    beside the scene (it includes the robot from there), MuJoCo's version, the physics
    timestep, and the scenario's control period and control box."""
    from tracking.plants._mujoco import mujoco
    from tracking.plants.world import SCENE_XML

    folder = Path(SCENE_XML if scene_xml is None else scene_xml).resolve().parent
    files = hashlib.sha256()
    for f in sorted(folder.glob("*.xml")):
        files.update(f.name.encode() + b"\0" + f.read_bytes())
    problem = None if scenario is None else (scenario.dt, tuple(scenario.robot.v_range),
                                             tuple(scenario.robot.w_range))
    return (str(folder), files.hexdigest(), mujoco.__version__, timestep, problem)


def _fingerprint_of(sim) -> str:
    from tracking.plants._mujoco import mujoco

    buf = np.zeros(mujoco.mj_sizeModel(sim.model), dtype=np.uint8)
    mujoco.mj_saveModel(sim.model, None, buf)
    h = hashlib.sha256(buf.tobytes())
    h.update(json.dumps({"dt": sim.scenario.dt, "format": FORMAT,
                         "substeps": SUBSTEPS}).encode())
    return h.hexdigest()[:20]


def identify(scenario=None, timestep: float | None = None, scene_xml=None, seed: int = 0,
             steps: int = 900, closed_loop_steps: int = 240,
             substeps: int = SUBSTEPS) -> Identification:
    """Excite the plant (noise off), fit the model on 2/3 of the excitation plus one
    closed-loop CEC run, report errors on the rest and on a second closed-loop run."""
    sim = _plant(identification_scenario(scenario), scene_xml, timestep)
    dt = sim.scenario.dt
    rng = np.random.default_rng(seed)
    lo, hi = sim.scenario.robot.u_min, sim.scenario.robot.u_max
    episodes = [record(sim, excitation(rng, steps // 3, lo, hi), i) for i in range(3)]
    train = [episodes[0], episodes[1], closed_loop(sim, "cec", closed_loop_steps, 0, 3)]
    held = episodes[2]
    check = closed_loop(sim, "cec", closed_loop_steps, 0, 4, {"margin": 0.25, "horizon": 8})
    data = Transitions.concat(train)
    model = fit(data, dt, _geometry(sim), substeps)
    return Identification(model=model, fingerprint=_fingerprint_of(sim), dt=dt,
                          timestep=float(sim.model.opt.timestep),
                          held_out=error_figures(model, held, dt),
                          closed_loop=error_figures(model, check, dt),
                          train_transitions=len(data))


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/tracking/identified``, or ``~/.cache/tracking/identified``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "tracking" / "identified"


_MEMO: dict[str, Identification] = {}


def identified(scenario=None, timestep: float | None = None, scene_xml=None,
               cache: bool = True, quiet: bool = False) -> Identification:
    """The identification of the plant for ``scenario``'s robot and control period: from
    memory, else from the cache, else fitted now (a few seconds) and cached."""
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
    from tracking.core.files import atomic_output

    with atomic_output(path) as fh:
        json.dump(ident.to_json(), fh, indent=2, allow_nan=False)
        fh.write("\n")


__all__ = ["ActuatedUnicycle", "Identification", "Transitions", "closed_loop", "error_figures",
           "excitation", "fit", "horizon_errors", "identified", "identify",
           "plant_fingerprint", "record", "residuals"]


def model_benchmark(scenario=None, timestep: float | None = None, seed: int = 7,
                    steps: int = 600, T: int = 10) -> dict[str, dict[str, dict]]:
    """Prediction errors of the Euler step, the exact arc and the identified model against
    the MuJoCo plant, on fresh excitation (seed ``seed``, never used by a fit) and on a
    closed-loop CEC run: ``{data set: {model name: error_figures}}``."""
    from tracking.plants.prediction import ArcModel, EulerModel

    ident = identified(scenario, timestep)
    sim = _plant(identification_scenario(scenario), None, timestep)
    dt = sim.scenario.dt
    rng = np.random.default_rng(seed)
    lo, hi = sim.scenario.robot.u_min, sim.scenario.robot.u_max
    sets = {
        "excitation": Transitions.concat([record(sim, excitation(rng, steps // 2, lo, hi), i)
                                          for i in range(2)]),
        "closed_loop": closed_loop(sim, "cec", 240, seed, 0, {"margin": 0.2, "horizon": 12}),
    }
    models = {"euler": EulerModel(), "arc": ArcModel(), "identified": ident.model}
    return {name: {m: error_figures(model, data, dt, T) for m, model in models.items()}
            for name, data in sets.items()}
