"""A video rendered and encoded in a second process, beside the run that it films.

A run's frames cost more than its steps: at the default 640x480, 900 frames took 18 s of
the main job's 24, one after the other in the simulation loop, measured on 2 cores. Here
the loop only sends each frame's poses (``qpos``, a few hundred bytes) down a pipe; a
spawned process owns the renderer and the encoder and draws the frames as they come. The
frames are the same as those drawn in the loop (the same :class:`VideoRecorder` draws
them from the same ``qpos``), and so is the file.

* The pipe is the only buffer: when the renderer falls behind by some 200 frames, the
  loop waits for it. :meth:`BackgroundVideo.finish` waits for the last frame, with a
  progress bar on a terminal.
* A failure in the renderer (no OpenGL, a full disk) is raised in this process at the
  next frame or at :meth:`~BackgroundVideo.finish`, as the same kind of error, and the
  unfinished file is removed. :meth:`~BackgroundVideo.close` stops the process.
"""

from __future__ import annotations

import multiprocessing
import pickle
import threading
from collections.abc import Callable
from multiprocessing.reduction import ForkingPickler
from pathlib import Path
from typing import Any

import numpy as np

from tracking.core.errors import UserError
from tracking.plants._mujoco import GLError

_START_TIMEOUT = 120.0  # [s] for the process to import, open a GL context and say so
_CLOSE_TIMEOUT = 10.0  # [s] for it to stop when asked, before it is killed


class BackgroundVideo:
    """The recorder ``factory(*args)`` (a :class:`~tracking.output.render.VideoRecorder`)
    living in a spawned process, driven by the same calls: :meth:`frame_qpos`,
    :meth:`set_plan`, :meth:`finish`, :meth:`close`. ``model`` is the world whose
    ``qpos`` the frames carry, ``options`` the recorder's
    :class:`~tracking.output.render.VideoOptions`."""

    def __init__(self, factory: Callable[..., Any], *args: Any, model: Any, options: Any,
                 progress: bool = False):
        self.model = model
        self.options = options
        self.progress = progress
        self.frames = 0  # sent
        # The recorder's arguments (the world: ~1 MB) go down the pipe, pickled here (a
        # failure is raised now), sent by a thread while the child starts: through the
        # spawn itself they would block this process on a child that never reads them.
        payload = ForkingPickler.dumps((factory, args))
        ctx = multiprocessing.get_context("spawn")
        self._rendered = ctx.Value("l", 0)
        self._stop = ctx.Event()  # out of band: the child stops without reading the pipe
        self._tmp = ctx.Array("c", 4096)  # the child's unfinished file, removed if killed
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve,
                                 args=(child, self._rendered, self._stop, self._tmp),
                                 name="tracking-video", daemon=True)
        try:
            self._proc.start()
        except BaseException:
            self._conn.close()
            child.close()
            raise
        child.close()
        self._handover = threading.Thread(target=self._hand_over, args=(payload,),
                                          daemon=True)
        self._handover.start()
        self._ready = False

    # ------------------------------------------------------------------ calls

    def frame_qpos(self, qpos: np.ndarray, t: float) -> None:
        """Draw the world posed at ``qpos`` as the frame at time ``t`` [s]."""
        self._send("frame_qpos", np.array(qpos, dtype=float), float(t))
        self.frames += 1

    def set_plan(self, plan: np.ndarray | None) -> None:
        """The controller's predicted positions to draw from the next frame on."""
        self._send("set_plan", None if plan is None else np.asarray(plan, dtype=float))

    def finish(self) -> Path:
        """Wait for the last frame, close the encoder and return the video's path."""
        self._send("finish")
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.frames, desc="video", unit="frame", leave=False)
        try:
            while not self._conn.poll(0.1):
                if bar is not None:
                    bar.update(self._rendered.value - bar.n)
                if not self._proc.is_alive() and not self._conn.poll():
                    break  # the reply says why
        finally:
            if bar is not None:
                bar.close()
        return Path(self._reply("finished"))

    def close(self) -> None:
        """Stop the process: it removes its unfinished video, or this one does after
        killing a process that did not stop."""
        if self._proc is None:
            return
        self._stop.set()
        self._proc.join(_CLOSE_TIMEOUT)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        left = self._tmp.value.decode()
        if left:
            Path(left).unlink(missing_ok=True)
        self._conn.close()  # a handover still under way fails and ends
        self._handover.join()
        self._proc.close()
        self._proc = None

    def __enter__(self) -> BackgroundVideo:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ the pipe

    def _hand_over(self, payload: bytes) -> None:
        try:
            self._conn.send_bytes(payload)
        except OSError:
            pass  # it died or was stopped: seen when it does not say it is ready

    def _send(self, name: str, *args: Any) -> None:
        if self._proc is None:
            raise RuntimeError("video: the recorder is closed")
        if not self._ready:
            self._handover.join(_START_TIMEOUT)
            if self._handover.is_alive() or not self._conn.poll(_START_TIMEOUT):
                raise RuntimeError("video: the renderer's process did not start within "
                                   f"{_START_TIMEOUT:.0f} s")
            self._reply("ready")
            self._ready = True
        if self._conn.poll():  # a message before the end is a failure
            self._reply("finished")
        try:
            self._conn.send((name, args))
        except OSError:  # it died: its last words, if any, say why
            self._reply("finished")

    def _reply(self, expected: str) -> Any:
        """The child's next message, when it is ``expected``; its failure raised here."""
        try:
            kind, value = self._conn.recv()
        except (EOFError, OSError):
            self._proc.join(_CLOSE_TIMEOUT)
            raise RuntimeError(
                f"video: the renderer's process stopped (exit code {self._proc.exitcode}); "
                "a script that films a run must start it under "
                "`if __name__ == \"__main__\":` (the process imports the script), or set "
                "video.background=false") from None
        if kind == expected:
            return value
        error, text = value
        raise {"gl": GLError, "user": UserError}.get(error, RuntimeError)(text)


def _serve(conn, rendered, stop, tmp) -> None:
    """The child: build the recorder, then do what the pipe says until finish, or until
    the parent is gone or asks it to stop."""
    try:
        factory, args = pickle.loads(conn.recv_bytes())
        recorder = factory(*args)
    except Exception as exc:
        conn.send(("error", _describe(exc)))
        return
    conn.send(("ready", None))
    with recorder:  # its unfinished file is removed on the way out
        while True:
            try:
                while not conn.poll(0.2):
                    if stop.is_set():
                        return
                if stop.is_set():
                    return
                name, call_args = conn.recv()
            except (EOFError, OSError):
                return  # the run is gone
            try:
                if name == "finish":
                    tmp.value = b""
                    conn.send(("finished", str(recorder.finish())))
                    return
                getattr(recorder, name)(*call_args)
            except Exception as exc:
                conn.send(("error", _describe(exc)))
                return
            if name == "frame_qpos":
                if rendered.value == 0 and recorder.unfinished is not None:
                    tmp.value = str(recorder.unfinished).encode()[:4095]
                rendered.value += 1


_MAX_TEXT = 4000  # characters of a failure sent back: a message, not a pipe's worth


def _describe(exc: Exception) -> tuple[str, str]:
    """What the parent raises for ``exc``: its kind and one line."""
    if isinstance(exc, GLError):
        return "gl", str(exc)[:_MAX_TEXT]
    if isinstance(exc, UserError):
        return "user", str(exc)[:_MAX_TEXT]
    return "bug", f"video: {type(exc).__name__}: {exc}"[:_MAX_TEXT]
