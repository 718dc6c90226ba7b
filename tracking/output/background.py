"""A video rendered and encoded in second processes, beside the run that it films.

A run's frames cost more than its steps: at the default 640x480, 900 frames took 18 s of
the main job's 24, one after the other in the simulation loop, measured on 2 cores. Here
the loop only sends each frame's poses (``qpos``, a few hundred bytes) down a pipe to
each of ``renderers`` spawned processes. Each owns a renderer and draws every
``renderers``-th frame (the first process frames 0, n, 2n, ..., the second 1, n + 1, ...);
the first also owns the encoder and takes the others' frames from a pipe each, in their
order. Every process keeps the robot's trail from every frame's pose, drawn or not
(:meth:`~tracking.output.render.VideoRecorder.skip_qpos`), so the frames are the same as
those drawn in the loop (the same :class:`VideoRecorder` draws them from the same
``qpos``), and so is the file.

* The pipes are the only buffers: when the renderers fall behind by some 200 frames, the
  loop waits for them, and a renderer waits for the encoder to take its last frame.
  :meth:`BackgroundVideo.finish` waits for the last frame, with a progress bar on a
  terminal.
* A failure in a renderer (no OpenGL, a full disk) is raised in this process at the
  next frame or at :meth:`~BackgroundVideo.finish`, as the same kind of error, and the
  unfinished file is removed. :meth:`~BackgroundVideo.close` stops the processes.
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

_START_TIMEOUT = 120.0  # [s] for a process to import, open a GL context and say so
_CLOSE_TIMEOUT = 10.0  # [s] for the processes to stop when asked, before they are killed
_POLL = 0.2  # [s] between looks at the stop event while a process waits


class BackgroundVideo:
    """The recorder ``factory(*args)`` (a :class:`~tracking.output.render.VideoRecorder`)
    living in ``renderers`` spawned processes, driven by the same calls:
    :meth:`frame_qpos`, :meth:`set_plan`, :meth:`finish`, :meth:`close`. ``model`` is the
    world whose ``qpos`` the frames carry, ``options`` the recorder's
    :class:`~tracking.output.render.VideoOptions`."""

    def __init__(self, factory: Callable[..., Any], *args: Any, model: Any, options: Any,
                 progress: bool = False, renderers: int = 1):
        self.model = model
        self.options = options
        self.progress = progress
        self.frames = 0  # sent
        n = max(1, int(renderers))
        # The recorder's arguments (the world: ~1 MB) go down the pipes, pickled here (a
        # failure is raised now), sent by a thread while the children start: through the
        # spawn itself they would block this process on a child that never reads them.
        payload = ForkingPickler.dumps((factory, args))
        ctx = multiprocessing.get_context("spawn")
        self._rendered = ctx.Value("l", 0)  # frames encoded
        self._stop = ctx.Event()  # out of band: the children stop without reading a pipe
        self._tmp = ctx.Array("c", 4096)  # the unfinished file, removed if killed
        # renderer i > 0 hands its frames to renderer 0 (the encoder) down peers[i - 1]
        peers = [ctx.Pipe(duplex=False) for _ in range(n - 1)]  # (receiving, sending)
        self._conns: list[Any] = []
        self._procs: list[Any] | None = []
        try:
            for i in range(n):
                ends = [r for r, _ in peers] if i == 0 else [peers[i - 1][1]]
                conn, child = ctx.Pipe()
                self._conns.append(conn)
                proc = ctx.Process(target=_serve, name=f"tracking-video-{i}", daemon=True,
                                   args=(child, i, n, ends, self._rendered, self._stop,
                                         self._tmp))
                try:
                    proc.start()
                finally:
                    child.close()
                self._procs.append(proc)
        except BaseException:
            self.close()
            raise
        finally:
            for ends in peers:  # this process's copies: a child gone is an EOF to the other
                for end in ends:
                    end.close()
        self._handover = threading.Thread(target=self._hand_over, args=(payload,),
                                          daemon=True)
        self._handover.start()
        self._ready = False

    @property
    def _proc(self) -> Any:
        """The process that encodes (the first)."""
        return self._procs[0] if self._procs else None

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
        encoder = self._conns[0]
        try:
            while not encoder.poll(0.1):
                if bar is not None:
                    bar.update(self._rendered.value - bar.n)
                if not self._proc.is_alive() and not encoder.poll():
                    break  # the reply says why
        finally:
            if bar is not None:
                bar.close()
        path = self._reply(0, "finished")
        for i in range(1, len(self._conns)):
            self._reply(i, "finished")
        return Path(path)

    def close(self) -> None:
        """Stop the processes: they remove their unfinished video, or this one does after
        killing a process that did not stop."""
        if self._procs is None:
            return
        self._stop.set()
        for proc in self._procs:
            proc.join(_CLOSE_TIMEOUT)
            if proc.is_alive():
                proc.kill()
                proc.join()
        left = self._tmp.value.decode()
        if left:
            Path(left).unlink(missing_ok=True)
        for conn in self._conns:
            conn.close()  # a handover still under way fails and ends
        if hasattr(self, "_handover"):
            self._handover.join()
        for proc in self._procs:
            proc.close()
        self._procs = None

    def __enter__(self) -> BackgroundVideo:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ the pipes

    def _hand_over(self, payload: bytes) -> None:
        try:
            for conn in self._conns:
                conn.send_bytes(payload)
        except OSError:
            pass  # one died or was stopped: seen when it does not say it is ready

    def _send(self, name: str, *args: Any) -> None:
        if self._procs is None:
            raise RuntimeError("video: the recorder is closed")
        if not self._ready:
            self._handover.join(_START_TIMEOUT)
            for i, conn in enumerate(self._conns):
                if self._handover.is_alive() or not conn.poll(_START_TIMEOUT):
                    raise RuntimeError("video: the renderer's process did not start within "
                                       f"{_START_TIMEOUT:.0f} s")
                self._reply(i, "ready")
            self._ready = True
        for i, conn in enumerate(self._conns):
            if conn.poll():  # a message before the end is a failure
                self._reply(i, "finished")
        message = ForkingPickler.dumps((name, args))  # pickled once for every process
        for i, conn in enumerate(self._conns):
            try:
                conn.send_bytes(message)
            except OSError:  # it died: its last words, if any, say why
                self._reply(i, "finished")

    def _reply(self, i: int, expected: str) -> Any:
        """Process ``i``'s next message, when it is ``expected``; a failure raised here
        (another process's own, where one stopped because that one did)."""
        kind, value = self._receive(i)
        if kind == expected:
            return value
        for j, conn in enumerate(self._conns):  # the first failure: a renderer's own
            if j != i and conn.poll():
                other = self._receive(j)
                if other[0] == "error":
                    kind, value = other
                    break
        error, text = value
        raise {"gl": GLError, "user": UserError}.get(error, RuntimeError)(text)

    def _receive(self, i: int) -> tuple[str, Any]:
        try:
            return self._conns[i].recv()
        except (EOFError, OSError):
            proc = self._procs[i]
            proc.join(_CLOSE_TIMEOUT)
            raise RuntimeError(
                f"video: the renderer's process stopped (exit code {proc.exitcode}); "
                "a script that films a run must start it under "
                "`if __name__ == \"__main__\":` (the process imports the script), or set "
                "video.background=false") from None


class _Stopped(Exception):
    """The parent asked the process to stop."""


def _serve(conn, index: int, count: int, peers: list, rendered, stop, tmp) -> None:
    """Renderer ``index`` of ``count``: build the recorder, then do what the pipe says
    until finish, or until the parent is gone or asks it to stop. It draws the frames
    whose number is ``index`` modulo ``count``; the first encodes them all, the frames of
    renderer i taken from ``peers[i - 1]``, and the others send theirs to it
    (``peers[0]``)."""
    try:
        factory, args = pickle.loads(conn.recv_bytes())
        recorder = factory(*args)
        recorder.encode = index == 0
    except Exception as exc:
        conn.send(("error", _describe(exc)))
        return
    conn.send(("ready", None))
    shape = (recorder.options.height, recorder.options.width, 3)
    frame = 0
    with recorder:  # its unfinished file is removed on the way out
        while True:
            try:
                _wait(conn, stop)
                name, call_args = conn.recv()
            except (_Stopped, EOFError, OSError):
                return  # asked to stop, or the run is gone
            try:
                if name == "finish":
                    if index > 0:
                        conn.send(("finished", None))
                        return
                    tmp.value = b""
                    conn.send(("finished", str(recorder.finish())))
                    return
                if name != "frame_qpos":
                    getattr(recorder, name)(*call_args)
                    continue
                owner, frame = frame % count, frame + 1
                if owner != index:
                    recorder.skip_qpos(*call_args)
                if index > 0:
                    if owner == index:
                        pixels = np.ascontiguousarray(recorder.frame_qpos(*call_args))
                        peers[0].send_bytes(pixels.reshape(-1))  # flat: its bytes
                    continue
                if owner == 0:
                    recorder.frame_qpos(*call_args)
                else:
                    recorder.append(_pixels(peers[owner - 1], stop, shape, owner))
                if rendered.value == 0 and recorder.unfinished is not None:
                    tmp.value = str(recorder.unfinished).encode()[:4095]
                rendered.value += 1
            except _Stopped:
                return
            except Exception as exc:
                conn.send(("error", _describe(exc)))
                return


def _wait(conn, stop) -> None:
    """Until ``conn`` has something to read; :class:`_Stopped` when asked to stop."""
    while not conn.poll(_POLL):
        if stop.is_set():
            raise _Stopped
    if stop.is_set():
        raise _Stopped


def _pixels(peer, stop, shape: tuple[int, int, int], owner: int) -> np.ndarray:
    """The next frame renderer ``owner`` drew, from its pipe ``peer``."""
    _wait(peer, stop)
    try:
        data = peer.recv_bytes()
    except (EOFError, OSError):
        raise RuntimeError(f"video: renderer {owner} stopped") from None
    return np.frombuffer(data, dtype=np.uint8).reshape(shape)


_MAX_TEXT = 4000  # characters of a failure sent back: a message, not a pipe's worth


def _describe(exc: Exception) -> tuple[str, str]:
    """What the parent raises for ``exc``: its kind and one line."""
    if isinstance(exc, GLError):
        return "gl", str(exc)[:_MAX_TEXT]
    if isinstance(exc, UserError):
        return "user", str(exc)[:_MAX_TEXT]
    return "bug", f"video: {type(exc).__name__}: {exc}"[:_MAX_TEXT]
