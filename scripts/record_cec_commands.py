"""Record, once, the command sequences of closed-loop CEC runs on the identification floor
that the plant's identification replays open loop (``tracking/plants/data/cec_commands.csv``;
:mod:`tracking.plants.identify`), so the plants layer never runs a controller.

    python scripts/record_cec_commands.py [--force]

Each run: CEC (planning with the Euler step: any command shaping will do for excitation)
tracks the default scenario's reference at its control period on the MuJoCo plant on the
open floor, noise off (CEC avoids the default arena's obstacles, which are not on the floor:
that only shapes its commands), for 240 steps. The runs: ``train`` (CEC's defaults, fitted),
``check`` (margin 0.25, horizon 8: the held-out closed-loop check) and ``benchmark``
(margin 0.2, horizon 12: ``tracking bench model``'s closed-loop set). The commands are
written with every digit (``repr``), and each run is replayed open loop from the file and
must give the closed loop's poses bit for bit. Rewriting the file changes every identified
model's fingerprint, so runs refit once.
"""

from __future__ import annotations

import argparse
import csv
import sys

import numpy as np

from tracking.controllers import make_controller
from tracking.plants import identify
from tracking.problem.scenario import load_scenario

RUNS = {"train": {}, "check": {"margin": 0.25, "horizon": 8},
        "benchmark": {"margin": 0.2, "horizon": 12}}
STEPS = 240


def closed_loop(options: dict) -> tuple[np.ndarray, np.ndarray]:
    """(commands (K, 2), poses (K+1, 3)) of one closed-loop run on the identification floor."""
    plant, sc = identify.identification_plant()
    ctrl = make_controller("cec", options)
    ctrl.reset(load_scenario("lissajous", {"time.dt": sc.dt}))
    plant.reset()
    xs, us = [plant.pose()], []
    for k in range(STEPS):
        u = np.asarray(ctrl.act(k, xs[-1].copy()), float)
        plant.step(u)
        ctrl.applied(u)
        us.append(u)
        xs.append(plant.pose())
    return np.array(us), np.array(xs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--force", action="store_true", help="overwrite the committed file")
    args = ap.parse_args()
    out = identify.COMMANDS_CSV
    if out.exists() and not args.force:
        print(f"{out} exists (pass --force to record it again)", file=sys.stderr)
        return 2
    runs = {name: closed_loop(opts) for name, opts in RUNS.items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["set", "step", "v", "w"])
        for name, (us, _) in runs.items():
            for k, u in enumerate(us):
                w.writerow([name, k, repr(float(u[0])), repr(float(u[1]))])
    identify._commands.cache_clear()
    plant, sc = identify.identification_plant()
    for i, (name, (us, xs)) in enumerate(runs.items()):
        data = identify.replay(plant, sc, name, i)
        exact = np.array_equal(data.u, us) and np.array_equal(data.x0, xs[:-1]) \
            and np.array_equal(data.x1, xs[1:])
        print(f"{name}: {len(us)} commands; replayed open loop, the closed loop's poses "
              f"{'exactly' if exact else 'NOT'}")
        if not exact:
            return 1
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
