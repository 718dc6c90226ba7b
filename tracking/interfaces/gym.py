"""The suite's tasks as Gymnasium environments.

``import tracking.interfaces.gym`` registers one environment per task of
:mod:`tracking.interfaces.suite` (ids in ``ENV_IDS``, e.g.
``tracking/diffdrive-lissajous_noisy-v0``)::

    import gymnasium as gym
    import tracking.interfaces.gym

    env = gym.make("tracking/diffdrive-lissajous_noisy-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=0)

Each is a native :class:`gymnasium.Env` (:class:`TrackingEnv`) around the suite's
environment, so the plant, the task, the observations, the reward and the episode are the
suite's (:mod:`tracking.interfaces.suite.diffdrive` documents them). Shimmy's
``DmControlCompatibilityV0`` wraps the suite's environments too, and Gymnasium's
``check_env`` passes through it on every task (the suite's noise comes from the task's
``random``, which its ``reset(seed=...)`` replaces); but it turns the suite's unbounded
observation specs into infinite Box bounds, and its ``reset(seed=s)`` does not in general
replay ``tracking run --sim mujoco --seed s``. Here ``reset(seed=s)`` reseeds everything as that run
does (:meth:`tracking.interfaces.suite.task.Track.reseed`: the random start and the noise),
and every observation has finite bounds from the arena and the reference. Gymnasium's
``check_env`` passes on every id without a warning.

Spaces: actions a Box of shape (2,), the task's (``*_normalised``: [-1, 1]², else the
(v, ω) ranges); observations a Dict of float64 Boxes with the suite's keys and shapes.
Positions and vectors are bounded by the diagonal of the box holding the arena, the
obstacles and the reference, wheel speeds by twice the motors' range; values are clipped to
the bounds (no physical state reaches them). ``terminated`` is always False (episodes never
end early); ``truncated`` is True at the task's time limit. ``info`` has ``pose`` (the true
(x, y, θ), for controllers that act on the state), and after a step ``collided``,
``contact_substeps``, ``stage_cost`` and ``control`` (the (v, ω) applied).
``render_mode="rgb_array"`` renders from camera ``render_camera`` (default ``top``) at
``render_width`` x ``render_height``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - the optional extra
    raise ImportError("tracking.interfaces.gym needs Gymnasium: "
                      "pip install 'tracking[gym]'") from exc

from tracking.interfaces import suite

NAMESPACE = "tracking"
VERSION = 0


def env_id(domain: str, task: str) -> str:
    """The Gymnasium id of a suite task."""
    return f"{NAMESPACE}/{domain}-{task}-v{VERSION}"


class TrackingEnv(gymnasium.Env):
    """A ``tracking.interfaces.suite`` task as a Gymnasium environment. ``task_kwargs`` go to
    the task (``time_limit``, ``random_start``, ``preview_steps``, ``obstacle_count``; for the
    ``scenario`` task also ``scenario``, ``overrides``, ``noise``, ``normalised_actions``)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, domain: str = "diffdrive", task: str = "lissajous", *,
                 render_mode: str | None = None, render_width: int = 320,
                 render_height: int = 240, render_camera: str = "top", **task_kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} "
                             f"or None, got {render_mode!r}")
        self.dm_env = suite.load(domain, task, task_kwargs=task_kwargs)
        self.task = self.dm_env.task
        self.scenario = self.task.scenario
        self.render_mode = render_mode
        self._render = (int(render_height), int(render_width), render_camera)
        self.metadata = dict(self.metadata, render_fps=1.0 / self.scenario.dt)
        spec = self.dm_env.action_spec()
        self.action_space = spaces.Box(spec.minimum, spec.maximum, shape=spec.shape,
                                       dtype=np.float64)
        self._low, self._high = self._observation_bounds()
        self.observation_space = spaces.Dict({
            key: spaces.Box(self._low[key], self._high[key], dtype=np.float64)
            for key in self._low})
        self._closed = False

    def _observation_bounds(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        sc = self.scenario
        xmin, xmax, ymin, ymax = sc.arena.bounds
        pts = [[xmin, ymin], [xmax, ymax]]
        pts += [[x + s * r, y + s * r] for x, y, r in sc.arena.obstacles for s in (-1, 1)]
        steps = self.task.episode_steps
        n = (int(steps) if math.isfinite(steps) else 1000) + self.task.preview_steps + 1
        pts += self.task._references(0, n)[:, :2].tolist()
        pts = np.array(pts)
        reach = float(np.hypot(*(pts.max(axis=0) - pts.min(axis=0))))
        wheel = 2.0 * float(np.abs(self.dm_env.physics.model.actuator_ctrlrange).max())
        low, high = {}, {}
        for key, shape in ((k, v.shape) for k, v in self.dm_env.observation_spec().items()):
            lo, hi = np.full(shape, -reach), np.full(shape, reach)
            if key == "pose":
                lo[:2], hi[:2] = (xmin, ymin), (xmax, ymax)
            if key in ("pose", "error", "preview"):
                lo[..., 2:], hi[..., 2:] = -1.0, 1.0
            if key == "wheel_speeds":
                lo[:], hi[:] = -wheel, wheel
            low[key], high[key] = lo, hi
        return low, high

    def _observation(self, time_step) -> dict[str, np.ndarray]:
        return {k: np.clip(np.asarray(v, dtype=np.float64), self._low[k], self._high[k])
                for k, v in time_step.observation.items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """A new episode; with ``seed``, the random start and the noise start anew from it."""
        super().reset(seed=seed)
        if seed is not None:
            self.task.reseed(seed)
        time_step = self.dm_env.reset()
        return self._observation(time_step), {"pose": self.dm_env.physics.pose()}

    def step(self, action):
        time_step = self.dm_env.step(np.asarray(action, dtype=np.float64))
        info = {"pose": self.dm_env.physics.pose(), "collided": bool(self.task.collided),
                "contact_substeps": int(self.task.contact_substeps),
                "stage_cost": float(self.task.stage_cost), "control": self.task.control.copy()}
        return (self._observation(time_step), float(time_step.reward), False,
                bool(time_step.last()), info)

    def prediction_model(self):
        """The plant's prediction model (:mod:`tracking.plants.identify`) for our controllers:
        ``controller.reset(env.unwrapped.scenario, env.unwrapped.prediction_model())``."""
        from tracking.plants.identify import identified

        return identified(self.scenario, float(self.dm_env.physics.model.opt.timestep)).model

    def action_from_control(self, u) -> np.ndarray:
        """The action that applies the control (v, ω) (the identity unless normalised)."""
        return self.task.action_from_control(u)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        height, width, camera = self._render
        return self.dm_env.physics.render(height=height, width=width, camera_id=camera)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.dm_env.close()


def make_env(domain: str, task: str, **kwargs: Any) -> TrackingEnv:
    """Entry point of the registered ids."""
    return TrackingEnv(domain, task, **kwargs)


ENV_IDS: tuple[str, ...] = tuple(env_id(d, t) for d, t in suite.ALL_TASKS)

for (_domain, _task), _id in zip(suite.ALL_TASKS, ENV_IDS, strict=True):
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point="tracking.interfaces.gym:make_env",
                           kwargs={"domain": _domain, "task": _task})

__all__ = ["ENV_IDS", "TrackingEnv", "env_id", "make_env"]
