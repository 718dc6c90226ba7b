"""Filming a run: a recorder (:class:`~tracking.output.render.VideoRecorder`, or the same
in second processes: :class:`~tracking.output.background.BackgroundVideo`) wired to a
simulator. A simulator with MuJoCo physics is filmed from inside its physics loop; any
other is replayed into the same world (:class:`PoseReplay`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tracking.output.background import BackgroundVideo
from tracking.output.render import VideoOptions, VideoRecorder, between, place
from tracking.plants.world import BASE_JOINT, build_model
from tracking.problem.scenario import Scenario


class PoseReplay:
    """Films a simulator without MuJoCo physics: after each control step, the frames due
    in (t_k, t_{k+1}] are drawn with the robot's pose interpolated between the states
    of steps k and k+1 (straight line, heading along the shorter arc)."""

    def __init__(self, recorder: VideoRecorder | BackgroundVideo):
        self.recorder = recorder
        self.model = recorder.model
        self._qpos = self.model.qpos0.copy()
        self._adr = int(self.model.jnt_qposadr[self.model.joint(BASE_JOINT).id])
        self._z = float(self.model.qpos0[self._adr + 2])
        self._previous: np.ndarray | None = None
        self._next_frame = 0

    def _show(self, pose: np.ndarray, t: float) -> None:
        place(self._qpos, self._adr, self._z, pose)
        self.recorder.frame_qpos(self._qpos, t)

    def __call__(self, k: int, state: np.ndarray, sim: Any, controller: Any) -> None:
        dt = sim.scenario.dt
        period = self.recorder.options.frame_period
        if self._previous is None or k == 0:
            start = np.array(sim.scenario.robot.start, dtype=float)
            self._previous, self._next_frame = start, 0
        self.recorder.set_plan(controller.plan())
        t0, t1 = k * dt, (k + 1) * dt
        a, b = self._previous, np.asarray(state, dtype=float)
        while self._next_frame * period <= t1 + 1e-9:
            t = self._next_frame * period
            self._show(between(a, b, (t - t0) / dt), t)
            self._next_frame += 1
        self._previous = b


def attach_video(recorder: VideoRecorder | BackgroundVideo, simulator: Any) -> list:
    """Connect ``recorder`` to ``simulator`` and return the observers for ``run(...)``.

    A simulator with ``add_frame_hook`` (MuJoCo) is filmed from its own physics, posed
    as it is at each frame's physics step (and the recorder must have been built on
    ``simulator.model``); any other is replayed."""
    if hasattr(simulator, "add_frame_hook"):
        period = recorder.options.frame_period
        simulator.add_frame_hook(
            period, lambda sim: recorder.frame_qpos(sim.data.qpos, sim.data.time))

        def keep_plan(k, state, sim, controller) -> None:
            recorder.set_plan(controller.plan())

        return [keep_plan]
    return [PoseReplay(recorder)]


def open_video(path: str | Path, scenario: Scenario, simulator: Any,
               options: VideoOptions | None = None, progress: bool = False
               ) -> tuple[VideoRecorder | BackgroundVideo, list]:
    """A recorder for ``simulator`` (on its own model when it has one), in a second
    process unless ``options.background`` is off, and its observers. ``progress``: a
    progress bar while :meth:`finish` waits for a background video's last frames."""
    options = options or VideoOptions()
    model = getattr(simulator, "model", None)
    if options.background:
        model = model if model is not None else build_model(scenario)
        recorder: VideoRecorder | BackgroundVideo = BackgroundVideo(
            VideoRecorder, path, scenario, options, model, model=model, options=options,
            progress=progress, renderers=options.renderers)
    else:
        recorder = VideoRecorder(path, scenario, options, model=model)
    try:
        observers = attach_video(recorder, simulator)
    except BaseException:
        recorder.close()
        raise
    return recorder, observers
