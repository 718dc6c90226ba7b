"""``tracking run`` and ``tracking scenarios``."""

from __future__ import annotations

import argparse
import sys

from tracking.cli import check_option_sets, check_outputs, parse_sets, seed, write_json_atomic
from tracking.controllers import CONTROLLERS, make_controller
from tracking.errors import UserError
from tracking.scenario import builtin_names, load_scenario, scenario_warnings
from tracking.sim import SIMULATORS, make_simulator


def add_problem_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments every command that runs the problem shares."""
    p.add_argument("--scenario", default="lissajous", metavar="NAME|PATH",
                   help="a built-in scenario name (see `tracking scenarios`) or a TOML file "
                   "(default: lissajous, the report's problem)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value or an option by dotted key, e.g. "
                   "--set cost.Q=5 --set cec.horizon=15 (repeatable)")


def register(sub) -> None:
    p = sub.add_parser("run", help="run one tracking experiment and report its metrics",
                       description="Run one controller on one simulator and scenario; print a "
                       "summary and optionally write the result JSON and a plot.")
    p.add_argument("--controller", default="baseline", choices=sorted(CONTROLLERS),
                   help="the controller (default: baseline)")
    p.add_argument("--sim", default="kinematic", choices=sorted(SIMULATORS),
                   help="the plant (default: kinematic)")
    add_problem_arguments(p)
    p.add_argument("--seed", type=seed, default=0, help="seed of the motion noise (default: 0)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=True,
                   help="motion noise w ~ N(0, diag(σ)²) on or off (default: on)")
    p.add_argument("--json", metavar="PATH", help="write the result file (SPEC.md) here")
    p.add_argument("--plot", metavar="PATH", help="write a figure of the run (PNG, PDF, SVG)")
    p.add_argument("--video", metavar="PATH", help="write an MP4 of the run, rendered offscreen "
                   "in MuJoCo (options: --set video.camera=top|overview|follow, video.width, "
                   "video.height, video.fps, video.speed)")
    p.add_argument("--policy", metavar="PATH", help="a policy file from `tracking gpi solve` "
                   "for --controller gpi (default: solve, or reuse the cached solve)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=cmd_run)

    s = sub.add_parser("scenarios", help="list the built-in scenarios, or generate some",
                       description="List the built-in scenarios with their reference and "
                       "arena; `tracking scenarios generate` writes procedural ones.")
    s.set_defaults(func=cmd_scenarios)
    from tracking.cli_generate import register as register_generate

    register_generate(s)


def cmd_run(args: argparse.Namespace) -> int:
    from tracking.run import run

    check_outputs({"--json": args.json, "--plot": args.plot, "--video": args.video}, args.force)
    if args.video and not args.video.lower().endswith(".mp4"):
        raise UserError(f"--video {args.video}: use a .mp4 file name")
    if args.plot and not args.plot.lower().endswith((".png", ".pdf", ".svg")):
        raise UserError(f"--plot {args.plot}: use a .png, .pdf or .svg file name")
    scenario_sets, option_sets = parse_sets(args.set)
    check_option_sets(option_sets)
    video_options = None
    if args.video:
        from tracking.options import build_options
        from tracking.render import VideoOptions

        video_options = build_options(VideoOptions, "video", option_sets.get("video"))
    scenario = load_scenario(args.scenario, scenario_sets)
    warnings = scenario_warnings(scenario)
    for line in warnings:
        print(f"tracking run: warning: {scenario.source}: {line}", file=sys.stderr)
    if args.policy is not None:
        if args.controller != "gpi":
            raise UserError("--policy: only for --controller gpi")
        if option_sets.get("gpi", {}).get("policy", args.policy) != args.policy:
            raise UserError("--policy and --set gpi.policy name different files: give one")
        option_sets.setdefault("gpi", {})["policy"] = args.policy
    controller = make_controller(args.controller, option_sets.get(args.controller),
                                 option_sets.get("safety"))
    simulator = make_simulator(args.sim, scenario, noise=args.noise,
                               options=option_sets.get(args.sim))
    recorder, observers = None, []
    try:
        if args.video:
            from tracking.render import open_video

            recorder, observers = open_video(args.video, scenario, simulator, video_options)
        result = run(scenario, simulator, controller, seed=args.seed, observers=observers,
                     record_plans=False, progress=args.progress)
        if recorder is not None:
            recorder.finish()
    finally:
        if recorder is not None:
            recorder.close()
        simulator.close()
    if not args.quiet:
        print(result.summary())
    if args.json:
        data = result.to_json()
        data["warnings"] = warnings
        write_json_atomic(args.json, data)
    if args.plot:
        from tracking.plot import plot_run

        plot_run(result, args.plot)
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    for name in builtin_names():
        sc = load_scenario(name)
        ref = sc.reference
        period = ref.period_steps
        print(f"{name:12s} {ref.kind:10s} {sc.steps:4d} steps of {sc.dt:g} s, "
              f"period {period if period else '-'} steps, {len(sc.arena.obstacles)} obstacles")
    return 0
