"""Measure CEC's real-time iteration (``cec.solver=rti``, the default: on MuJoCo with
FATROP's full solve on the steps near an obstacle or wall) beside FATROP's full solve on
the default scenario, both plants: noise off (seed 0), then noisy seeds 0-4, the variants
interleaved run by run in one process (scripts/cec_codegen_table.py's measurement). On
MuJoCo the iteration alone (``rti_full_near=off``) is measured too. Prints one line per
run and the README's table as Markdown.

    python scripts/cec_rti_table.py [--seeds 5] [--json PATH]
"""

from __future__ import annotations

import argparse

from cec_codegen_table import measure, report

VARIANTS = {
    "kinematic": [{"solver": "fatrop", "codegen": "auto"},
                  {"solver": "rti", "codegen": "auto", "rti_iterations": 1},
                  {"solver": "rti", "codegen": "auto", "rti_iterations": 3},
                  {"solver": "rti", "codegen": "auto"}],
    "mujoco": [{"solver": "fatrop", "codegen": "auto"},
               {"solver": "rti", "codegen": "auto", "rti_iterations": 3,
                "rti_full_near": "off"},
               {"solver": "rti", "codegen": "auto", "rti_full_near": "off"},
               {"solver": "rti", "codegen": "auto"}],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    report({plant: measure(plant, args.seeds, VARIANTS) for plant in VARIANTS}, args.json)


if __name__ == "__main__":
    main()
