"""Figures of a run: the arena with reference and path above, the errors over time below."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tracking.problem.metrics import tracking_errors

if TYPE_CHECKING:
    from tracking.experiments.run import RunResult


def plot_run(result: RunResult, path: str | Path, title: str | None = None) -> Path:
    """Write a figure of ``result`` to ``path`` (format from the suffix) and return it.

    Top: arena walls, obstacles (and their outline inflated by the footprint radius when it
    is > 0), the reference (dashed), the robot's path, start and end markers, and the steps
    that collided. Bottom: position error [m] and heading error [rad] against time.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    sc = result.scenario
    states, refs = result.states, result.refs
    t = np.arange(len(states)) * sc.dt
    pos_err, head_err = tracking_errors(states, refs)

    fig = plt.figure(figsize=(8.0, 10.0), layout="constrained")
    grid = fig.add_gridspec(3, 1, height_ratios=[3.2, 1, 1])
    ax = fig.add_subplot(grid[0])
    xmin, xmax, ymin, ymax = sc.arena.bounds
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, lw=2.0,
                           ec="0.2", label="arena"))
    radius = sc.robot.radius
    for i, (cx, cy, r) in enumerate(sc.arena.obstacles):
        ax.add_patch(Circle((cx, cy), r, fc="0.55", ec="0.3", label="obstacle" if i == 0 else None))
        if radius > 0:
            ax.add_patch(Circle((cx, cy), r + radius, fill=False, ls=":", ec="0.3",
                                label=f"inflated by footprint {radius:g} m" if i == 0 else None))
    ax.plot(refs[:, 0], refs[:, 1], "--", color="tab:blue", lw=1.2, label="reference")
    ax.plot(states[:, 0], states[:, 1], "-", color="tab:orange", lw=1.5, label="robot")
    ax.plot(*states[0, :2], "o", color="tab:green", ms=8, label="start")
    ax.plot(*states[-1, :2], "s", color="tab:red", ms=8, label="end")
    hits = np.flatnonzero(result.collided) + 1
    if hits.size:
        ax.plot(states[hits, 0], states[hits, 1], "x", color="red", ms=8, mew=2,
                label=f"collision ({hits.size} steps)")
    pad = 0.25
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    m = result.metrics
    ax.set_title(title or (
        f"{result.controller} / {result.sim} on {sc.name}, noise {'on' if result.noise else 'off'}"
        f", seed {result.seed}\ntracking_error {m['tracking_error']:.2f}, position RMSE "
        f"{m['position_rmse']:.3f} m, min clearance {m['min_clearance']:.3f} m"
    ), fontsize=10)

    ax_p = fig.add_subplot(grid[1])
    ax_p.plot(t, pos_err, color="tab:orange")
    ax_p.set_ylabel("‖p − r‖ [m]")
    ax_p.grid(alpha=0.3)
    ax_h = fig.add_subplot(grid[2], sharex=ax_p)
    ax_h.plot(t, head_err, color="tab:purple")
    ax_h.axhline(0.0, color="0.5", lw=0.8)
    ax_h.set_ylabel("wrap(θ − α) [rad]")
    ax_h.set_xlabel("time [s]")
    ax_h.grid(alpha=0.3)
    for a in (ax_p, ax_h):
        for k in hits:
            a.axvline(k * sc.dt, color="red", alpha=0.25, lw=1.0)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
