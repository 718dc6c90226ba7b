"""Figures of a run: the arena with reference and path above, the errors over time below."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tracking.problem.metrics import tracking_errors

if TYPE_CHECKING:
    from tracking.experiments.run import RunResult
    from tracking.problem.scenario import Scenario


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_arena(ax, sc: Scenario, pad: float = 0.25) -> None:
    """Arena walls, obstacles and their outline inflated by the footprint radius (when it is
    > 0), on equal axes with a small margin around the walls."""
    from matplotlib.patches import Circle, Rectangle

    xmin, xmax, ymin, ymax = sc.arena.bounds
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, lw=2.0,
                           ec="0.2", label="arena"))
    radius = sc.robot.radius
    for i, (cx, cy, r) in enumerate(sc.arena.obstacles):
        ax.add_patch(Circle((cx, cy), r, fc="0.55", ec="0.3", label="obstacle" if i == 0 else None))
        if radius > 0:
            ax.add_patch(Circle((cx, cy), r + radius, fill=False, ls=":", ec="0.3",
                                label=f"inflated by footprint {radius:g} m" if i == 0 else None))
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)


def draw_path(ax, result: RunResult, color: str, label: str, markers: bool = True) -> None:
    """The robot's path of ``result``, its start and end, and the steps that collided."""
    states = result.states
    ax.plot(states[:, 0], states[:, 1], "-", color=color, lw=1.5, label=label)
    if markers:
        ax.plot(*states[0, :2], "o", color="tab:green", ms=8, label="start")
        ax.plot(*states[-1, :2], "s", color="tab:red", ms=8, label="end")
    hits = np.flatnonzero(result.collided) + 1
    if hits.size:
        ax.plot(states[hits, 0], states[hits, 1], "x", color="red", ms=8, mew=2,
                label=f"collision ({hits.size} steps)")


def draw_errors(ax_p, ax_h, result: RunResult, color: str, label: str | None = None,
                hit_color: str = "red") -> None:
    """Position and heading error of ``result`` against time, collisions marked."""
    dt = result.scenario.dt
    t = np.arange(len(result.states)) * dt
    pos_err, head_err = tracking_errors(result.states, result.refs)
    ax_p.plot(t, pos_err, color=color, label=label)
    ax_h.plot(t, head_err, color=color, label=label)
    for a in (ax_p, ax_h):
        for k in np.flatnonzero(result.collided) + 1:
            a.axvline(k * dt, color=hit_color, alpha=0.25, lw=1.0)


def figure(plt):
    """The figure's three axes: arena above, position and heading error below."""
    fig = plt.figure(figsize=(8.0, 10.0), layout="constrained")
    grid = fig.add_gridspec(3, 1, height_ratios=[3.2, 1, 1])
    ax = fig.add_subplot(grid[0])
    ax_p = fig.add_subplot(grid[1])
    ax_h = fig.add_subplot(grid[2], sharex=ax_p)
    ax_p.set_ylabel("‖p − r‖ [m]")
    ax_h.axhline(0.0, color="0.5", lw=0.8)
    ax_h.set_ylabel("wrap(θ − α) [rad]")
    ax_h.set_xlabel("time [s]")
    for a in (ax_p, ax_h):
        a.grid(alpha=0.3)
    return fig, ax, ax_p, ax_h


def save(fig, plt, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(result: RunResult, path: str | Path, title: str | None = None) -> Path:
    """Write a figure of ``result`` to ``path`` (format from the suffix) and return it.

    Top: arena walls, obstacles (and their outline inflated by the footprint radius when it
    is > 0), the reference (dashed), the robot's path, start and end markers, and the steps
    that collided. Bottom: position error [m] and heading error [rad] against time.
    """
    plt = _pyplot()
    sc, refs = result.scenario, result.refs
    fig, ax, ax_p, ax_h = figure(plt)
    draw_arena(ax, sc)
    ax.plot(refs[:, 0], refs[:, 1], "--", color="tab:blue", lw=1.2, label="reference")
    draw_path(ax, result, "tab:orange", "robot")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    m = result.metrics
    ax.set_title(title or (
        f"{result.controller} / {result.sim} on {sc.name}, noise {'on' if result.noise else 'off'}"
        f", seed {result.seed}\ntracking_error {m['tracking_error']:.2f}, position RMSE "
        f"{m['position_rmse']:.3f} m, min clearance {m['min_clearance']:.3f} m"
    ), fontsize=10)
    draw_errors(ax_p, ax_h, result, "tab:orange")
    return save(fig, plt, path)
