"""Regenerate the README's plant-model table: one-step and 10-step prediction errors of
the Euler step, the exact arc and the identified model against the MuJoCo plant.

    python scripts/model_table.py [--update-readme]
"""

from __future__ import annotations

import argparse

from _tables import machine, splice_readme

from tracking.experiments.bench.model import table
from tracking.plants.identify import model_benchmark


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--update-readme", action="store_true")
    args = ap.parse_args()
    text = table(model_benchmark()) + (
        f"\n\nMeasured by `python scripts/model_table.py` (`tracking bench model`; {machine()}): "
        "RMS errors against the MuJoCo plant with noise off, on 600 steps of fresh "
        "excitation (another seed than the fit's) and on a closed-loop CEC run's commands "
        "(recorded once, `tracking/plants/data/cec_commands.csv`) replayed open loop; the "
        "10-step errors roll each model forward with the commands that were applied.")
    print(text)
    if args.update_readme:
        splice_readme("model", text)


if __name__ == "__main__":
    main()
