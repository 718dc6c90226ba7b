"""A video encoder fed by a thread, so that a frame's encoding overlaps the next one's
rendering.

Handing a 640x480 frame to the encoder (imageio's pipe to ffmpeg) cost 1.6 ms of a 13 ms
frame, measured in the main job's renderer: most of it waiting on the pipe while ffmpeg
takes the previous frame. :class:`ThreadedWriter` queues the frame and returns; one
thread writes the frames to the encoder in their order. A failure of the encoder (a full
disk, ffmpeg gone) is raised by the next :meth:`~ThreadedWriter.append_data` or by
:meth:`~ThreadedWriter.close`, and the frames after it are dropped.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

import numpy as np

_QUEUED = 4  # frames waiting for the encoder at most (~1.2 MB each at 640x480)


class ThreadedWriter:
    """``writer`` (an imageio writer: ``append_data``, ``close``) driven by a thread."""

    def __init__(self, writer: Any, queued: int = _QUEUED):
        self._writer = writer
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=queued)
        self._error: BaseException | None = None  # the encoder's; later frames dropped
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="tracking-encoder",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            if self._error is None:
                try:
                    self._writer.append_data(frame)
                except BaseException as exc:  # raised in the caller's thread
                    self._error = exc

    def append_data(self, frame: np.ndarray) -> None:
        """Queue ``frame`` for the encoder (it is written later: it is made read-only, so
        a caller cannot change it meanwhile); the encoder's failure so far, raised."""
        self._raise()
        frame.flags.writeable = False
        self._queue.put(frame)

    def close(self) -> None:
        """Encode the queued frames, close the encoder, and raise its failure, if any (once:
        closing again does nothing, as closing imageio's writer again does)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._thread.is_alive():
                self._queue.put(None)
                self._thread.join()
            self._raise()
        finally:
            self._writer.close()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error
