"""Regenerate the README's frame of a comparison video: `tracking compare` films CEC, GPI
and the baseline on the default scenario (kinematic plant, noise on, seed 0), and the frame
at ``--at`` seconds of simulated time is written as a PNG.

    python scripts/compare_frame.py [--out videos/compare_frame.png] [--at 20]
        [--controllers cec,gpi,baseline] [--set KEY=VALUE ...]

The video itself goes to a temporary folder (``--video`` keeps it). GPI solves its policy
once (a few minutes) and caches it, as ``tracking run`` does.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import imageio.v3 as iio

from tracking.interfaces.cli import main as tracking
from tracking.output.render import VideoOptions

FPS = 5.0  # frames per second of video: enough to pick a moment, quick to render


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", default="videos/compare_frame.png")
    ap.add_argument("--at", type=float, default=20.0, help="simulated time of the frame [s]")
    ap.add_argument("--controllers", default="cec,gpi,baseline")
    ap.add_argument("--video", help="keep the video here (default: a temporary file)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    options = VideoOptions(fps=FPS)
    with tempfile.TemporaryDirectory() as tmp:
        video = args.video or str(Path(tmp) / "compare.mp4")
        sets = [f"video.fps={FPS}", *args.set]
        code = tracking(["compare", "--controllers", args.controllers, "--video", video,
                         "--force", *[w for s in sets for w in ("--set", s)]])
        if code:
            return code
        frames = iio.imread(video)
        index = min(round(args.at / options.frame_period), len(frames) - 1)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        iio.imwrite(args.out, frames[index], optimize=True)
    print(f"wrote {args.out}: frame {index} of {len(frames)} (t = "
          f"{index * options.frame_period:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
