"""The figure of ``tracking compare``: several runs of one scenario overlaid, each
controller in its own colour (:data:`PALETTE`, which the comparison video uses too)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from tracking.core.errors import UserError
from tracking.output.plot import _pyplot, draw_arena, draw_errors, draw_path, figure, save

if TYPE_CHECKING:
    from tracking.experiments.run import RunResult

# One colour per controller, in the order given (RGB): none near the reference's blue
# (0.15, 0.35, 0.95), the obstacles' red or the floor's grey.
PALETTE: tuple[tuple[float, float, float], ...] = (
    (1.00, 0.50, 0.00),  # orange
    (0.10, 0.70, 0.20),  # green
    (0.85, 0.10, 0.75),  # magenta
    (0.60, 0.90, 0.10),  # lime
    (0.55, 0.30, 0.10),  # brown
    (0.10, 0.10, 0.10),  # black
)

def colours(n: int) -> list[tuple[float, float, float]]:
    """The first ``n`` colours of :data:`PALETTE`."""
    if not 1 <= n <= len(PALETTE):
        raise UserError(f"--controllers: compare 1 to {len(PALETTE)} controllers, got {n}")
    return list(PALETTE[:n])


def plot_compare(labels: Sequence[str], results: Sequence[RunResult],
                 path: str | Path) -> Path:
    """A figure of ``results`` overlaid, one colour per label: the arena, the reference
    (dashed) and every path above, each run's position and heading errors below."""
    plt = _pyplot()
    first = results[0]
    sc = first.scenario
    fig, ax, ax_p, ax_h = figure(plt)
    draw_arena(ax, sc)
    ax.plot(first.refs[:, 0], first.refs[:, 1], "--", color="tab:blue", lw=1.2,
            label="reference")
    ax.plot(*first.states[0, :2], "o", color="0.2", ms=7, label="start")
    for label, result, rgb in zip(labels, results, colours(len(labels)), strict=True):
        draw_path(ax, result, rgb, label, markers=False)
        ax.plot(*result.states[-1, :2], "s", color=rgb, ms=7)
        draw_errors(ax_p, ax_h, result, rgb, label, hit_color=rgb)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax_p.legend(fontsize=8)
    ax.set_title(f"{', '.join(labels)} / {first.sim} on {sc.name}, noise "
                 f"{'on' if first.noise else 'off'}, seed {first.seed}", fontsize=10)
    return save(fig, plt, path)
