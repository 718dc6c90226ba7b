"""``tracking compare``: several controllers on one scenario, seed(s) and plant, in one
video, one figure and one table."""

from __future__ import annotations

import argparse
import sys

from tqdm import tqdm

from tracking.controllers import controller_class, controller_name, make_controller
from tracking.core.errors import UserError
from tracking.core.files import STDOUT, atomic_output, check_outputs, write_json_atomic
from tracking.experiments.arguments import (
    add_problem_arguments,
    check_option_sets,
    parse_sets,
    seed,
    warn_unused,
)
from tracking.experiments.compare import markdown, summary, to_json
from tracking.experiments.run import RunResult
from tracking.experiments.sweep.spec import parse_seeds
from tracking.interfaces.cli import show_progress
from tracking.interfaces.cli.run import check_output_names, problem, simulate, video_options
from tracking.output.compare import PALETTE, plot_compare
from tracking.plants import SIMULATORS, make_simulator


def register(sub) -> None:
    p = sub.add_parser(
        "compare", help="run several controllers on one problem and show them side by side",
        description="Run each controller with the same scenario, seed(s) and plant; print "
        "their metrics side by side (Markdown), and optionally write one video with every "
        "robot, one overlaid figure and the table as JSON or Markdown.")
    p.add_argument("--controllers", required=True, metavar="NAME,NAME,...",
                   help="the controllers to compare, comma-separated (e.g. cec,gpi,baseline; "
                   f"1 to {len(PALETTE)})")
    p.add_argument("--sim", default="kinematic", choices=sorted(SIMULATORS),
                   help="the plant (default: kinematic)")
    add_problem_arguments(p)
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=seed, default=None,
                       help="seed of the motion noise (default: 0)")
    seeds.add_argument("--seeds", metavar="SEEDS",
                       help="several seeds: N, N-M or a comma list (0-9); the table gives "
                       "means and 95%% CIs, the video and the figure show the first seed")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=True,
                   help="motion noise w ~ N(0, diag(σ)²) on or off (default: on)")
    p.add_argument("--video", metavar="PATH", help="write an MP4 with every robot in the "
                   "arena (options: --set video.KEY as for `tracking run`)")
    p.add_argument("--plot", metavar="PATH",
                   help="write a figure of the paths and errors, overlaid (PNG, PDF, SVG)")
    p.add_argument("--json", metavar="PATH", help="write the comparison as JSON ('-': stdout)")
    p.add_argument("--md", metavar="PATH", help="write the Markdown table to a file too")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="a progress bar on stderr (default: when stderr is a terminal)")
    p.add_argument("--quiet", action="store_true",
                   help="print nothing on success: no table, progress bar or message")
    p.set_defaults(func=cmd_compare)


def controller_names(text: str) -> list[str]:
    """``--controllers a,b,c``: names that resolve to controllers, each once."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UserError(f"--controllers {text!r}: give at least one controller name")
    if len(names) > len(PALETTE):
        raise UserError(f"--controllers {text}: at most {len(PALETTE)} controllers, "
                        f"got {len(names)}")
    for name in names:
        if names.count(name) > 1:
            raise UserError(f"--controllers {text}: {name!r} is given twice")
        try:
            controller_class(name)
        except UserError as exc:
            reason = str(exc).removeprefix("--controller: ")
            raise UserError(f"--controllers {name}: {reason}") from None
    return [controller_name(name) for name in names]  # module:Class -> its class's name


def _check_outputs(args: argparse.Namespace) -> None:
    check_output_names(args)
    check_outputs({"--json": args.json, "--plot": args.plot, "--video": args.video,
                   "--md": args.md}, args.force)


def run_all(args: argparse.Namespace, names: list[str], seeds: tuple[int, ...],
            scenario, option_sets: dict) -> dict[str, list[RunResult]]:
    """Every controller on every seed, each built once and reset for every run."""
    progress = show_progress(args)
    bar = tqdm(total=len(names) * len(seeds), desc="compare", unit="run",
               disable=not progress)
    runs: dict[str, list[RunResult]] = {}
    policy = option_sets.get("gpi", {}).get("policy")
    try:
        for name in names:
            controller = make_controller(name, option_sets.get(name), option_sets.get("safety"))
            runs[name] = []
            for s in seeds:
                simulator = make_simulator(args.sim, scenario, noise=args.noise,
                                           options=option_sets.get(args.sim))
                one = argparse.Namespace(**{**vars(args), "seed": s, "policy": policy,
                                            "video": None})
                runs[name].append(simulate(one, scenario, controller, simulator, None,
                                           progress))
                bar.update()
    finally:
        bar.close()
    return runs


def cmd_compare(args: argparse.Namespace) -> int:
    _check_outputs(args)
    names = controller_names(args.controllers)
    seeds = parse_seeds(args.seeds) if args.seeds is not None else (args.seed or 0,)
    scenario_sets, option_sets = parse_sets(args.set)
    check_option_sets(option_sets)
    warn_unused("compare", option_sets, {*names, args.sim, "safety"}
                | ({"video"} if args.video else set()),
                f"--controllers {','.join(names)} --sim {args.sim}"
                + ("" if args.video else ", no --video"))
    video = video_options(args, option_sets)
    scenario, warnings = problem(args, scenario_sets, "compare")
    runs = run_all(args, names, seeds, scenario, option_sets)

    table = markdown(summary(runs))
    if not args.quiet and args.md != STDOUT:
        # the table keeps out of a JSON file written to stdout
        print(table, file=sys.stderr if args.json == STDOUT else sys.stdout)
    if args.md:
        with atomic_output(args.md, encoding="utf-8") as fh:
            fh.write(table + "\n")
    if args.json:
        write_json_atomic(args.json, to_json(runs, warnings))
    firsts = [results[0] for results in runs.values()]
    if args.plot:
        plot_compare(names, firsts, args.plot)
    if video is not None:
        from tracking.output.compare_video import write_video

        write_video(args.video, names, firsts, video, show_progress(args))
    return 0
