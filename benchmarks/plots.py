"""Figures: one trial's tree and path on its map, the success-rate-vs-time curve and best cost vs time.

Uses matplotlib's object API with the Agg canvas (no pyplot, no global backend switch), so that
plotting works in worker processes and headless machines alike.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from ditree_envs.problem import PlanningProblem

#: One colour per planner, in the order planners first appear.
PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
           "#bcbd22", "#17becf"]
#: One line style and one marker per planner, so that curves stay apart without colour too.
LINESTYLES = ["-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1))]
MARKERS = ["o", "s", "^", "D", "v", "P", "X", "<", ">", "h"]


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    return buf.getvalue()


def trial_png(problem: PlanningProblem, path_states: np.ndarray | None, tree: np.ndarray | None,
              row: dict[str, Any]) -> bytes:
    """The map, the planner's tree (``[E, 2, 2]`` planar edges), the validated path, start and goal."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    maze = problem.maze
    h, w = maze.shape
    scale = 7.0 / max(h, w)
    fig = _figure(max(3.0, w * scale) + 0.5, max(3.0, h * scale) + 0.7)
    ax = fig.add_subplot(1, 1, 1)
    xmin, xmax, ymin, ymax = maze.bounds
    ax.imshow(maze.grid, cmap="Greys", vmin=0, vmax=1.4, extent=(xmin, xmax, ymin, ymax),
              origin="upper", interpolation="nearest")
    if tree is not None and len(tree):
        edges = np.asarray(tree, dtype=float).reshape(-1, 2, 2)
        ax.add_collection(LineCollection(edges, colors="#4a90d9", linewidths=0.4, alpha=0.6))
    if path_states is not None and len(path_states):
        xy = problem.robot.position(path_states)
        colour = "#d62728" if row.get("valid") is False else "#2ca02c"
        ax.plot(xy[:, 0], xy[:, 1], color=colour, linewidth=1.8)
    start = problem.robot.position(problem.start)
    ax.plot(start[0], start[1], marker="o", color="#1f3b73", markersize=6)
    ax.add_patch(Circle(tuple(problem.goal), problem.goal_tolerance, color="#2ca02c", alpha=0.45))
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    t = row.get("time_to_solution_s")
    when = f", {t:.2f} s" if row.get("success") and t is not None else ""
    ax.set_title(f"{row.get('planner')} on {row.get('scenario')} #{row.get('trial')}: "
                 f"{row.get('status')}{when}", fontsize=9)
    ax.tick_params(labelsize=7)
    return _png(fig)


def _marker_indices(k: int, slot: int, slots: int, per_curve: int = 8) -> list[int]:
    """Indices (into ``[start, t_1..t_k, end]``) of the points that get a marker.

    At most ``per_curve`` of the k solutions, staggered by the curve's ``slot`` so that markers of
    curves that coincide do not sit on each other, plus the end point (the final success rate).
    """
    if k <= per_curve:
        picks = list(range(1, k + 1))
    else:
        step = k / per_curve
        offset = step * (slot % max(slots, 1)) / max(slots, 1)
        picks = sorted({min(k, 1 + int(offset + j * step)) for j in range(per_curve)})
    return picks + [k + 1]


def success_curve_png(curves: Sequence[tuple[str, np.ndarray, int]], time_limit_s: float,
                      title: str, paper: dict[str, float] | None = None) -> bytes:
    """:func:`success_curve_figure` as PNG bytes."""
    return _png(success_curve_figure(curves, time_limit_s, title, paper))


def success_curve_figure(curves: Sequence[tuple[str, np.ndarray, int]], time_limit_s: float,
                         title: str, paper: dict[str, float] | None = None):
    """Empirical CDF of time to first solution per planner (log time axis, failures never count).

    Each planner has its own colour, line style and (hollow) marker, and the lines narrow from the
    first planner to the last, so that curves that coincide (few trials, or every trial solved)
    stay visible. The time axis starts just below the earliest solution and ends at the budget.

    Args:
        curves: ``(planner, sorted solution times of the successful trials, number of trials)``.
        time_limit_s: right end of the axis (the budget).
        paper: optional paper success rates (%) at 120 s to mark, by planner; the caller decides
            whether the run is comparable.
    """
    fig = _figure(7.4, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    firsts = [float(np.min(c[1])) for c in curves if len(c[1])]
    earliest = max(min(firsts), 1e-4) if firsts else time_limit_s / 1000.0
    t_min = min(0.8 * earliest, 0.5 * time_limit_s)
    for i, (name, times, n) in enumerate(curves):
        colour = PALETTE[i % len(PALETTE)]
        ts = np.sort(np.asarray(times, dtype=float))
        xs = np.concatenate([[t_min], ts, [time_limit_s]])
        ys = np.concatenate([[0.0], np.arange(1, len(ts) + 1) / max(n, 1), [len(ts) / max(n, 1)]]) * 100
        ax.step(xs, ys, where="post", color=colour, linewidth=max(3.2 - 0.5 * i, 1.0),
                linestyle=LINESTYLES[i % len(LINESTYLES)], marker=MARKERS[i % len(MARKERS)],
                markersize=7, markerfacecolor="none", markeredgewidth=1.4,
                markevery=_marker_indices(len(ts), i, len(curves)), clip_on=False, zorder=3 + 0.1 * i,
                label=f"{name} ({len(ts)}/{n})")
        if paper and name in paper:
            ax.plot([120.0], [paper[name]], marker="x", color=colour, markersize=9, mew=2, clip_on=False,
                    zorder=5)
    if paper:
        ax.plot([], [], "kx", label="paper, 120 s")
    ax.set_xscale("log")
    ax.set_xlim(t_min, time_limit_s)
    ax.set_ylim(-3, 103)  # so that curves at 0 % and 100 % are not hidden under the frame
    ax.set_xlabel("planning time budget [s]")
    ax.set_ylabel("trials solved [%]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    return fig


def cost_curve_png(curves: Sequence[Any], time_limit_s: float, ylabel: str, title: str) -> bytes:
    """:func:`cost_curve_figure` as PNG bytes."""
    return _png(cost_curve_figure(curves, time_limit_s, ylabel, title))


def cost_curve_figure(curves: Sequence[Any], time_limit_s: float, ylabel: str, title: str):
    """Best cost against planning time per planner (Planner Arena's best-cost plot), over a panel
    with the share of trials that have a solution.

    Args:
        curves: :class:`benchmarks.cost_report.Curve`-like objects: ``planner``, the time grid
            ``t``, ``median``, ``q25`` and ``q75`` of the best cost (nan before any solution),
            ``solved`` (trials with a solution at each time) and ``n`` (the planner's trials).
        time_limit_s: right end of the (log) time axis.
    """
    fig = _figure(7.4, 5.2)
    grid = fig.add_gridspec(2, 1, height_ratios=[3.2, 1.0], hspace=0.08)
    ax = fig.add_subplot(grid[0])
    share = fig.add_subplot(grid[1], sharex=ax)
    for i, c in enumerate(curves):
        colour = PALETTE[i % len(PALETTE)]
        style = LINESTYLES[i % len(LINESTYLES)]
        t = np.asarray(c.t, dtype=float)
        ok = np.asarray(c.solved) > 0
        k = int(np.max(c.solved)) if len(c.solved) else 0
        band = np.asarray(c.solved) > 1  # a range needs two trials
        ax.fill_between(t, c.q25, c.q75, where=band, step="post", color=colour, alpha=0.15, linewidth=0)
        ax.step(t, np.where(ok, c.median, np.nan), where="post", color=colour,
                linewidth=max(2.6 - 0.4 * i, 1.0), linestyle=style, label=f"{c.planner} ({k}/{c.n})")
        share.step(t, 100.0 * np.asarray(c.solved) / max(c.n, 1), where="post", color=colour,
                   linewidth=max(2.2 - 0.3 * i, 1.0), linestyle=style)
    ax.set_xscale("log")
    ax.set_xlim(float(curves[0].t[0]) if curves else time_limit_s / 1000.0, time_limit_s)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.tick_params(labelbottom=False)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
              title="median, 25–75 %", title_fontsize=8)
    share.set_ylim(-3, 103)
    share.set_ylabel("solved [%]", fontsize=8)
    share.set_xlabel("planning time [s]")
    share.grid(True, which="both", alpha=0.3)
    share.tick_params(labelsize=8)
    return fig
