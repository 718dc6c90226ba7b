"""``tracking identify``: fit (or show) the MuJoCo plant's prediction model."""

from __future__ import annotations

import argparse
import json

from tracking.core.errors import UserError
from tracking.core.files import check_outputs


def register(sub) -> None:
    p = sub.add_parser("identify", help="identify the MuJoCo plant's prediction model",
                       description="Drive the MuJoCo plant open loop (noise off) with steps, "
                       "reversals, ramps and the recorded commands of a closed-loop CEC run, "
                       "fit the wheels' torque-limited response by least squares and print "
                       "the held-out one-step and 10-step errors. Runs use the cached fit on "
                       "their own; this command refits and shows it.")
    p.add_argument("--sim", default="mujoco", choices=["mujoco"],
                   help="the plant (only MuJoCo has an identified model)")
    p.add_argument("--timestep", type=float, default=None,
                   help="physics step [s] (default: the model's)")
    p.add_argument("--out", metavar="PATH", help="also write the model and figures (JSON)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.set_defaults(func=cmd_identify)


def cmd_identify(args: argparse.Namespace) -> int:
    from tracking.plants.identify import cache_dir, identify, save

    if args.timestep is not None and not 0.0 < args.timestep <= 0.05:
        raise UserError(f"--timestep: must be in (0, 0.05] s, got {args.timestep}")
    check_outputs({"--out": args.out}, args.force)
    ident = identify(timestep=args.timestep)
    save(ident, cache_dir() / f"{ident.fingerprint}.json")
    if args.out:
        save(ident, args.out)
    print(f"identified model of the MuJoCo plant (fingerprint {ident.fingerprint}, "
          f"{ident.train_transitions} transitions fitted)")
    print(json.dumps(ident.model.params(), indent=2))
    for name, figs in (("held-out excitation", ident.held_out),
                       ("held-out closed loop (replayed)", ident.closed_loop)):
        print(f"{name}: one-step {1000 * figs['one_step_position_rms_m']:.2f} mm, "
              f"{1000 * figs['one_step_heading_rms_rad']:.2f} mrad RMS; "
              f"{figs['horizon_steps']}-step {1000 * figs['horizon_position_rms_m']:.2f} mm, "
              f"{1000 * figs['horizon_heading_rms_rad']:.2f} mrad RMS")
    return 0
