"""``tracking run`` and ``tracking scenarios``."""

from __future__ import annotations

import argparse
import shlex
import sys

from tracking.controllers import controller_name, make_controller
from tracking.controllers.gpi.policy_file import PolicyMismatch
from tracking.core.errors import UserError
from tracking.core.files import STDOUT, check_outputs, write_json_atomic
from tracking.core.options import build_options
from tracking.experiments.arguments import (
    add_problem_arguments,
    check_option_sets,
    parse_sets,
    seed,
    warn_unused,
)
from tracking.experiments.run import run
from tracking.interfaces.cli import show_progress
from tracking.output.plot import plot_run
from tracking.plants import SIMULATORS, make_simulator, plant_scenario
from tracking.problem.scenario import builtin_names, load_scenario, scenario_warnings


def register(sub) -> None:
    p = sub.add_parser("run", help="run one tracking experiment and report its metrics",
                       description="Run one controller on one simulator and scenario; print a "
                       "summary and optionally write the result JSON and a plot.")
    p.add_argument("--controller", default="baseline", metavar="NAME|MODULE:CLASS",
                   help="the controller: baseline, cec, gpi, an installed plugin (see "
                   "`tracking controllers`) or an importable module:Class (default: baseline)")
    p.add_argument("--sim", default="kinematic", choices=sorted(SIMULATORS),
                   help="the plant (default: kinematic)")
    add_problem_arguments(p)
    p.add_argument("--seed", type=seed, default=0, help="seed of the motion noise (default: 0)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=True,
                   help="motion noise w ~ N(0, diag(σ)²) on or off (default: on)")
    p.add_argument("--json", metavar="PATH",
                   help="write the result file (docs/result-file.md) here")
    p.add_argument("--plot", metavar="PATH", help="write a figure of the run (PNG, PDF, SVG)")
    p.add_argument("--video", metavar="PATH", help="write an MP4 of the run, rendered offscreen "
                   "in MuJoCo (options: --set video.camera=top|overview|follow, video.width, "
                   "video.height, video.fps, video.speed)")
    p.add_argument("--policy", metavar="PATH", help="a policy file from `tracking gpi solve` "
                   "for --controller gpi (default: solve, or reuse the cached solve)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="a progress bar on stderr (default: when stderr is a terminal)")
    p.add_argument("--quiet", action="store_true",
                   help="print nothing on success: no summary, progress bar or message")
    p.set_defaults(func=cmd_run)

    s = sub.add_parser("scenarios", help="list the built-in scenarios, or generate some",
                       description="List the built-in scenarios with their reference and "
                       "arena; `tracking scenarios generate` writes procedural ones.")
    s.set_defaults(func=cmd_scenarios)
    from tracking.interfaces.cli.generate import register as register_generate

    register_generate(s)


def check_output_names(args: argparse.Namespace) -> None:
    """The output files may be written (``--force`` or new) and have usable suffixes."""
    check_outputs({"--json": args.json, "--plot": args.plot, "--video": args.video}, args.force)
    if args.video and not args.video.lower().endswith(".mp4"):
        raise UserError(f"--video {args.video}: use a .mp4 file name")
    if args.plot and not args.plot.lower().endswith((".png", ".pdf", ".svg")):
        raise UserError(f"--plot {args.plot}: use a .png, .pdf or .svg file name")


def video_options(args: argparse.Namespace, option_sets: dict):
    """The ``--set video.KEY`` options, checked, when a video is asked for (the renderer is
    imported only then: it chooses the OpenGL backend, which a run without video needs not)."""
    if not args.video:
        return None
    from tracking.output.render import VideoOptions

    return build_options(VideoOptions, "video", option_sets.get("video"))


def problem(args: argparse.Namespace, scenario_sets: dict, command: str = "run"):
    """The scenario as the plant ``--sim`` realises it, and its warnings (printed)."""
    scenario = load_scenario(args.scenario, scenario_sets)
    warnings = scenario_warnings(scenario)
    for line in warnings:
        print(f"tracking {command}: warning: {scenario.source}: {line}", file=sys.stderr)
    return plant_scenario(args.sim, scenario), warnings


def _policy_option(args: argparse.Namespace, option_sets: dict) -> None:
    """``--policy FILE`` as ``--set gpi.policy=FILE``, for GPI only."""
    if args.policy is None:
        return
    if controller_name(args.controller) != "gpi":
        raise UserError("--policy: only for --controller gpi")
    if option_sets.get("gpi", {}).get("policy", args.policy) != args.policy:
        raise UserError("--policy and --set gpi.policy name different files: give one")
    option_sets.setdefault("gpi", {})["policy"] = args.policy


def simulate(args: argparse.Namespace, scenario, controller, simulator,
             video, progress: bool):
    """One run, filmed to ``args.video`` when asked; the simulator is closed after it."""
    recorder, observers = None, []
    try:
        if video is not None:
            from tracking.output.filming import open_video

            recorder, observers = open_video(args.video, scenario, simulator, video, progress)
        try:
            result = run(scenario, simulator, controller, seed=args.seed,
                         observers=observers, record_plans=False, progress=progress)
        except PolicyMismatch as exc:
            raise UserError(f"{exc}; solve it for this run with `{solve_command(args)}`") \
                from None
        if recorder is not None:
            recorder.finish()
    finally:
        if recorder is not None:
            recorder.close()
        simulator.close()
    return result


def cmd_run(args: argparse.Namespace) -> int:
    check_output_names(args)
    name = controller_name(args.controller)  # a module:Class gets its --set namespace here
    scenario_sets, option_sets = parse_sets(args.set)
    check_option_sets(option_sets)
    warn_unused("run", option_sets, {name, args.sim, "safety"}
                | ({"video"} if args.video else set()),
                f"--controller {args.controller} --sim {args.sim}"
                + ("" if args.video else ", no --video"))
    video = video_options(args, option_sets)
    scenario, warnings = problem(args, scenario_sets)
    _policy_option(args, option_sets)
    controller = make_controller(name, option_sets.get(name), option_sets.get("safety"))
    simulator = make_simulator(args.sim, scenario, noise=args.noise,
                               options=option_sets.get(args.sim))
    result = simulate(args, scenario, controller, simulator, video, show_progress(args))
    if not args.quiet:
        # the summary keeps out of a result file written to stdout
        print(result.summary(), file=sys.stderr if STDOUT in (args.json,) else sys.stdout)
    if args.json:
        data = result.to_json()
        data["warnings"] = warnings
        write_json_atomic(args.json, data)
    if args.plot:
        plot_run(result, args.plot)
    return 0


def solve_command(args: argparse.Namespace) -> str:
    """The `tracking gpi solve` command whose policy fits this run: same scenario, plant,
    scenario values, gpi solver options and plant options."""
    from tracking.controllers.gpi.options import ONLINE_FIELDS
    from tracking.experiments.arguments import SCENARIO_TABLES

    keep = []
    for item in args.set:
        top, _, rest = item.partition("=")[0].strip().partition(".")
        if top in SCENARIO_TABLES or top == args.sim or (top == "gpi"
                                                          and rest not in ONLINE_FIELDS):
            keep.append(item)
    words = ["tracking", "gpi", "solve", "--scenario", args.scenario, "--sim", args.sim]
    for item in keep:
        words += ["--set", item]
    words += ["--out", args.policy or "policy.npz", "--force"]
    return shlex.join(words)


def cmd_scenarios(args: argparse.Namespace) -> int:
    for name in builtin_names():
        sc = load_scenario(name)
        ref = sc.reference
        period = ref.period_steps
        print(f"{name:12s} {ref.kind:10s} {sc.steps:4d} steps of {sc.dt:g} s, "
              f"period {period if period else '-'} steps, {len(sc.arena.obstacles)} obstacles")
    return 0
