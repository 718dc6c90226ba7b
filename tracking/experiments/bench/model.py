"""``tracking bench model``: how well the Euler step, the exact arc and the identified model
predict the MuJoCo plant, one step and T = 10 steps ahead."""

from __future__ import annotations

import argparse

from tracking.core.files import check_outputs, write_json_atomic

FIELDS = ("one_step_position_rms_m", "one_step_heading_rms_rad", "horizon_position_rms_m",
          "horizon_heading_rms_rad")


def register(sub) -> None:
    p = sub.add_parser("model", help="prediction errors of the plant models against MuJoCo",
                       description="One-step and 10-step position and heading RMS errors "
                       "of the Euler step, the exact arc and the identified model against "
                       "the MuJoCo plant (noise off), on fresh excitation and on a "
                       "recorded closed-loop CEC run's commands, replayed. Targets for the "
                       "identified model: one-step <= 5 mm and <= 5 mrad.")
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    p.add_argument("--force", action="store_true", help="overwrite --json")
    p.set_defaults(func=cmd_bench)


def table(figures: dict) -> str:
    lines = ["| data | model | one-step position [mm] | one-step heading [mrad] | "
             "10-step position [mm] | 10-step heading [mrad] |", "|---|---|---|---|---|---|"]
    for data, by_model in figures.items():
        for name, f in by_model.items():
            lines.append(f"| {data} | {name} | " + " | ".join(
                f"{1000 * f[k]:.2f}" for k in FIELDS) + " |")
    return "\n".join(lines)


def cmd_bench(args: argparse.Namespace) -> int:
    from tracking.plants.identify import model_benchmark

    check_outputs({"--json": args.json}, args.force)
    figures = model_benchmark()
    print(table(figures))
    if args.json:
        # The layout: for each model name its four figures (on the excitation),
        # and every data set in full beside it.
        out = {name: {k: f[k] for k in FIELDS} for name, f in figures["excitation"].items()}
        out["by_data"] = figures
        write_json_atomic(args.json, out)
    return 0
