"""Measure CEC's real-time iteration (``cec.solver=rti``) beside the default FATROP solve on
the default scenario, both plants: noise off (seed 0), then noisy seeds 0-4, the variants
interleaved run by run in one process (scripts/cec_codegen_table.py's measurement). Prints
one line per run and the README's table as Markdown.

    python scripts/cec_rti_table.py [--seeds 5] [--json PATH]
"""

from __future__ import annotations

import argparse
import json

from cec_codegen_table import measure, rows

VARIANTS = {
    plant: [{"solver": "fatrop", "codegen": "auto"},
            {"solver": "rti", "codegen": "auto", "rti_iterations": 1},
            {"solver": "rti", "codegen": "auto"}]
    for plant in ("kinematic", "mujoco")
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    results = {plant: measure(plant, args.seeds, VARIANTS) for plant in VARIANTS}
    print("| plant | solver | noise off: median / p99 ms | noisy seeds, all steps | "
          "speed-up (noisy median) | tracking_error off / noisy mean | collisions | "
          "rescues (noisy) |")
    print("|---|---|---|---|---|---|---|---|")
    for plant, res in results.items():
        print("\n".join(rows(plant, res)))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh)


if __name__ == "__main__":
    main()
