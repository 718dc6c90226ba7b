"""The threaded encoder: the same file as the encoder driven in line, its frames in order,
and an encoder's failure raised in the caller's thread, never lost."""

from __future__ import annotations

import imageio.v2 as imageio
import numpy as np
import pytest

from tracking.output.encoder import ThreadedWriter


def _frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    base = rng.integers(0, 255, size=(48, 64, 3), dtype=np.uint8)
    return [np.roll(base, 3 * k, axis=1) for k in range(n)]


def _writer(path):
    return imageio.get_writer(str(path), format="FFMPEG", mode="I", fps=30, codec="libx264",
                              quality=7, pixelformat="yuv420p", macro_block_size=2,
                              ffmpeg_log_level="error", output_params=["-preset", "veryfast"])


def test_the_threaded_encoder_writes_the_file_the_encoder_writes_in_line(tmp_path):
    frames = _frames(40)
    inline = _writer(tmp_path / "inline.mp4")
    for f in frames:
        inline.append_data(f.copy())
    inline.close()
    threaded = ThreadedWriter(_writer(tmp_path / "threaded.mp4"), queued=2)
    for f in frames:
        threaded.append_data(f.copy())
    threaded.close()
    threaded.close()  # again: nothing
    assert (tmp_path / "threaded.mp4").read_bytes() == (tmp_path / "inline.mp4").read_bytes()
    back = [im for im in imageio.get_reader(str(tmp_path / "threaded.mp4"))]
    assert len(back) == len(frames)
    # in their order: each decoded frame is nearest its own source frame
    for k, im in enumerate(back):
        errors = [np.abs(im.astype(int) - f).mean() for f in frames]
        assert int(np.argmin(errors)) == k


class _FailingEncoder:
    """An encoder whose disk fills at its third frame."""

    def __init__(self):
        self.written, self.closed = [], 0

    def append_data(self, frame):
        if len(self.written) == 2:
            raise OSError(28, "No space left on device")
        self.written.append(frame)

    def close(self):
        self.closed += 1


def test_an_encoders_failure_is_raised_by_the_next_frame_or_close_and_later_frames_dropped():
    enc = _FailingEncoder()
    writer = ThreadedWriter(enc, queued=1)
    frame = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(OSError, match="No space left"):
        for _ in range(50):
            writer.append_data(frame.copy())
    assert len(enc.written) == 2
    with pytest.raises(OSError, match="No space left"):
        writer.close()
    assert enc.closed == 1 and len(enc.written) == 2
    writer.close()
    assert enc.closed == 1

    late = ThreadedWriter(_FailingEncoder())
    for _ in range(3):
        late.append_data(frame.copy())  # the third fails in the thread, after this returns
    with pytest.raises(OSError, match="No space left"):
        late.close()


def test_a_queued_frame_cannot_be_changed_before_it_is_written(tmp_path):
    writer = ThreadedWriter(_writer(tmp_path / "v.mp4"))
    frame = _frames(1)[0].copy()
    writer.append_data(frame)
    with pytest.raises(ValueError, match="read-only"):
        frame[0, 0, 0] = 1
    writer.close()
