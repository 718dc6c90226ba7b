"""``tracking safety kernel``: compute (or load from the cache) the safe set of a computed
filter (``safety.method``: the safe-probability set by default, the robust viability
kernel) for a scenario and plant, print its figures, and draw its slices."""

from __future__ import annotations

import argparse
import math
import resource

import numpy as np

from tracking.controllers.kernel import KernelSpec, kernel_for
from tracking.controllers.kernel_grid import prev_cell
from tracking.controllers.safe_probability import (
    ProbabilitySpec,
    probability_for,
    share_at_least,
)
from tracking.controllers.safety import AVOIDING_DELTA, SafetyOptions, filter_delta
from tracking.core.errors import UserError
from tracking.core.files import check_outputs
from tracking.core.options import build_options
from tracking.experiments.arguments import add_problem_arguments, parse_sets
from tracking.output.plot import _pyplot, draw_arena, save
from tracking.plants import SIMULATORS, make_simulator, plant_scenario
from tracking.problem.scenario import load_scenario

HEADINGS = (0.0, 0.5 * math.pi, math.pi, -0.5 * math.pi)  # the slices drawn


def register(sub) -> None:
    p = sub.add_parser("safety", help="the safety filter's computed safe set",
                       description="The computed safe sets the safety filter keeps the robot "
                       "in: the robust viability kernel (--set safety.method=kernel) and the "
                       "safe-probability set (--set safety.method=probability).")
    ssub = p.add_subparsers(dest="safety_command", metavar="ACTION", parser_class=type(p))
    ssub.required = True
    k = ssub.add_parser("kernel", help="compute the kernel and draw its slices",
                        description="Compute the safe set of safety.method for a scenario on "
                        "a plant's prediction model (or take it from the cache), print its "
                        "figures and, with --plot, draw its slices at a few headings over "
                        "the arena (the robot at rest before, on a plant with lag): the "
                        "safe-probability set by default (safety.delta, safety.horizon, "
                        "safety.margin=0), the robust viability kernel with --set "
                        "safety.method=kernel (safety.k=3).")
    add_problem_arguments(k)
    k.add_argument("--sim", default="kinematic", choices=sorted(SIMULATORS),
                   help="the plant whose prediction model the kernel is computed on "
                   "(default: kinematic)")
    k.add_argument("--plot", metavar="PNG", help="draw the kernel's slices here")
    k.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    k.set_defaults(func=cmd_kernel)


def cmd_kernel(args: argparse.Namespace) -> int:
    if args.plot:
        check_outputs({"--plot": args.plot}, args.force)
    scenario_sets, option_sets = parse_sets(args.set)
    unknown = sorted(set(option_sets) - {"safety"})
    if unknown:
        raise UserError(f"--set {unknown[0]}.*: `safety kernel` takes only scenario values "
                        "and safety.* options")
    options = build_options(SafetyOptions, "safety", option_sets.get("safety"))
    if options.method not in ("probability", "kernel"):
        raise UserError(f"safety.method={options.method}: that filter computes no set; "
                        "`safety kernel` draws safety.method=probability or kernel")
    scenario = plant_scenario(args.sim, load_scenario(args.scenario, scenario_sets))
    model = make_simulator(args.sim, scenario, noise=False).prediction_model()
    if options.method == "probability":
        return _probability(args, options, scenario, model)
    kernel = kernel_for(scenario, model, KernelSpec(k=options.k,
                                                    margin=max(options.margin, 0.0)))
    info = kernel.info
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(f"safety kernel: {scenario.name} on {args.sim} ({model.name} model), key {kernel.key}")
    print(f"grid: {len(kernel.x)} x {len(kernel.y)} x {len(kernel.theta)} headings x "
          f"{len(kernel.prev)} previous commands; {info['controls']} controls")
    print(f"disturbance box: ±{kernel.box[0]:.3f} m, ±{kernel.box[1]:.3f} m, "
          f"±{kernel.box[2]:.3f} rad (k = {info['k']:g}); one-period probability of "
          f"leaving it {info['leave_probability']:.4f}")
    print(f"viable: {info['viable_cells']} of {info['free_cells']} collision-free cells "
          f"({info['viable_cells'] / max(info['free_cells'], 1):.1%}) after "
          f"{info['iterations']} iterations, computed in {info['time_s']:.1f} s; peak memory "
          f"(process RSS) {peak:.2f} GB")
    if args.plot:
        print(f"wrote {plot_kernel(kernel, scenario, args.plot)}")
    return 0


def _probability(args, options, scenario, model) -> int:
    """``safety.method=probability`` (the default): the safe-probability set."""
    spec = ProbabilitySpec(horizon=options.horizon, margin=max(options.margin, 0.0))
    safe = probability_for(scenario, model, spec)
    delta = filter_delta(options.delta, False)
    info, level = safe.info, 1.0 - delta
    whose = (f"; safety.delta = -1: a blind controller's, {AVOIDING_DELTA:g} for CEC and GPI"
             if options.delta < 0 else "")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(f"safe probability: {scenario.name} on {args.sim} ({model.name} model), key "
          f"{safe.key}")
    print(f"grid: {len(safe.x)} x {len(safe.y)} x {len(safe.theta)} headings x "
          f"{len(safe.prev)} previous commands; {info['controls']} controls")
    sig = info["noise_cells"]
    print(f"noise: σ = {sig[0] * safe.hx:.3f} m, {sig[1] * safe.hy:.3f} m, "
          f"{sig[2] * safe.htheta:.4f} rad a period (the model's error bound included)")
    print(f"safe: {share_at_least(safe, level):.1%} of the collision-free cells keep clear "
          f"for {spec.horizon} periods with probability >= {level:g} (delta = "
          f"{delta:g}{whose}); {info['steps']} backward steps, computed in "
          f"{info['time_s']:.1f} s; peak memory (process RSS) {peak:.2f} GB")
    if args.plot:
        print(f"wrote {plot_kernel(safe, scenario, args.plot, level)}")
    return 0


def plot_kernel(kernel, scenario, path: str, level: float | None = None):
    """The kernel's slices at :data:`HEADINGS` (the previous command at rest), over the
    arena: green where the robot may be with that heading. For a safe-probability set
    (``level`` given): its probability of staying clear, dark green from ``level`` up."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(HEADINGS), figsize=(4.2 * len(HEADINGS), 4.6))
    rest = np.clip(np.zeros(2), scenario.robot.u_min, scenario.robot.u_max)
    p = int(prev_cell(kernel.prev, kernel.prev_shape, rest)) if len(kernel.prev) > 1 else 0
    extent = (kernel.x[0] - kernel.hx / 2, kernel.x[-1] + kernel.hx / 2,
              kernel.y[0] - kernel.hy / 2, kernel.y[-1] + kernel.hy / 2)
    for ax, th in zip(axes, HEADINGS, strict=True):
        t = int(np.rint((th + math.pi) / kernel.htheta)) % len(kernel.theta)
        if level is None:
            ax.imshow(kernel.viable[p, t].T, origin="lower", extent=extent, cmap="Greens",
                      vmin=0, vmax=1.6, interpolation="nearest")
        else:
            W = kernel.W[p, t]
            ax.imshow(np.where(W >= level, 1.0, 0.55 * W).T, origin="lower",
                      extent=extent, cmap="Greens", vmin=0, vmax=1.6,
                      interpolation="nearest")
        draw_arena(ax, scenario)
        ax.arrow(0.0, 0.0, 0.5 * math.cos(th), 0.5 * math.sin(th), width=0.04, color="k")
        ax.set_title(f"heading {math.degrees(kernel.theta[t]):.0f}°")
    if level is None:
        fig.suptitle(f"safety kernel of {scenario.name} (green: safe to be there with the "
                     f"heading of the arrow; ±{kernel.box[0]:.2f} m disturbance box)")
    else:
        fig.suptitle(f"safe probability of {scenario.name} (dark green: clear for "
                     f"{kernel.info['spec']['horizon']} periods with probability >= "
                     f"{level:g} with the heading of the arrow; paler: lower)")
    fig.tight_layout()
    return save(fig, plt, path)
