"""``tracking gpi solve``: solve the GPI problem offline and write a policy file."""

from __future__ import annotations

import argparse
import resource

from tracking.core.errors import UserError
from tracking.core.files import check_outputs
from tracking.experiments.arguments import add_problem_arguments, parse_sets
from tracking.plants import SIMULATORS, plant_scenario, simulator_class


def register(sub) -> None:
    p = sub.add_parser("gpi", help="solve the GPI controller's problem offline",
                       description="Generalized policy iteration on the discretised "
                       "(time, error) space: solve once, reuse with "
                       "`tracking run --controller gpi --policy FILE`.")
    gsub = p.add_subparsers(dest="gpi_command", metavar="ACTION", parser_class=type(p))
    gsub.required = True
    s = gsub.add_parser("solve", help="solve and write a policy file (.npz)",
                        description="Solve the scenario's stochastic tracking problem by GPI "
                        "and write the grid, value function, policy, options and scenario "
                        "fingerprint to a .npz file. Grid options: --set gpi.KEY=VALUE; a "
                        "default grid over gpi.max_memory_gb is reduced automatically.")
    add_problem_arguments(s)
    s.add_argument("--sim", default="kinematic", choices=sorted(SIMULATORS),
                   help="solve the problem as this plant sees it (mujoco: the chassis "
                   "footprint as robot radius), for `tracking run --sim` (default: kinematic)")
    s.add_argument("--out", required=True, metavar="PATH", help="the policy file to write")
    s.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    s.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    s.set_defaults(func=cmd_solve)


def cmd_solve(args: argparse.Namespace) -> int:
    from tracking.controllers.gpi import fitted_options, solve_policy, tqdm_progress
    from tracking.controllers.gpi.options import GPIOptions
    from tracking.controllers.gpi.policy_file import save_policy
    from tracking.controllers.gpi.problem import describe_problem
    from tracking.core.options import build_options
    from tracking.problem.scenario import load_scenario

    if not args.out.endswith(".npz"):
        raise UserError(f"--out {args.out}: a policy file name must end in .npz")
    check_outputs({"--out": args.out}, args.force)
    scenario_sets, option_sets = parse_sets(args.set)
    unknown = sorted(set(option_sets) - {"gpi", args.sim})
    if unknown:
        raise UserError(f"--set {unknown[0]}.*: `gpi solve` takes only scenario values and "
                        "gpi.* options (and those of --sim)")
    options = build_options(GPIOptions, "gpi", option_sets.get("gpi"))
    if args.sim in option_sets:  # checked, though the plant's options do not change the problem
        build_options(simulator_class(args.sim).Options, args.sim, option_sets[args.sim])
    scenario = plant_scenario(args.sim, load_scenario(args.scenario, scenario_sets))
    options, reduced = fitted_options(scenario, options)  # a default grid over the limit
    callback, bar = tqdm_progress(disable=True if args.quiet else None)
    try:
        data, sol, problem = solve_policy(scenario, options, callback, reduced)
    finally:
        bar.close()
    save_policy(args.out, data)
    if not args.quiet:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
        print(f"gpi solve: {scenario.name} (fingerprint {scenario.fingerprint()})")
        print(f"grid: {describe_problem(problem)}")
        print(f"{'converged' if sol.converged else 'NOT converged'}: {sol.stop_reason}; "
              f"{sol.iterations} improvement steps, {sol.eval_sweeps} evaluation sweeps")
        print(f"residuals: {', '.join(f'{r:.3g}' for r in sol.residuals)}")
        print(f"solve time: {data.info['total_time_s']:.1f} s (building the problem "
              f"{data.info['build_time_s']:.1f} s, iterating {sol.solve_time_s:.1f} s)   "
              f"peak memory (process RSS): "
              f"{peak:.2f} GB")
        print(f"wrote {args.out}")
    return 0
