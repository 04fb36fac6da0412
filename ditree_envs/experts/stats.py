"""What the sampler will learn from: statistics of an expert dataset, as text and as a plot.

Covers episode counts and lengths (and how many 64-step training windows they give), the speed,
throttle and steering states, both rate actions (with the share at their limits), the clearance
of the footprint to the walls, where on the map the data lies, and the generator's drop report.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..car import dynamics
from ..car.robot import CAR
from ..maze import Maze

CHUNK = 64  # the learner predicts 64 actions; an episode of T steps gives max(0, T - 64) windows


@dataclass
class DatasetStats:
    """Per-episode and per-step arrays of a car dataset (per-step ones as float32)."""

    lengths: np.ndarray        # [E] steps per episode
    travelled: np.ndarray      # [E] metres driven
    min_clearance: np.ndarray  # [E] smallest footprint clearance in the episode [m]
    v: np.ndarray              # per state row
    D: np.ndarray
    delta: np.ndarray
    clearance: np.ndarray
    xy: np.ndarray             # [N, 2]
    u_D: np.ndarray            # per action
    u_delta: np.ndarray

    @classmethod
    def from_episodes(cls, episodes: Iterable[tuple], maze: Maze) -> DatasetStats:
        """Collect from ``(states[T+1, 6], actions[T, 2])`` pairs on ``maze``, or from
        ``(states, actions, episode_maze)`` triples (a dataset on several maps): the clearance is
        measured on the episode's map, and only episodes on ``maze`` count for the coverage plot."""
        cols: dict[str, list] = {k: [] for k in ("lengths", "travelled", "min_clearance", "v", "D",
                                                  "delta", "clearance", "xy", "u_D", "u_delta")}
        for states, actions, *on in episodes:
            s = np.asarray(states, dtype=np.float64)
            a = np.asarray(actions)
            m = on[0] if on else maze
            c = CAR.clearance(m, s)
            cols["lengths"].append(len(a))
            cols["travelled"].append(float(np.hypot(*np.diff(s[:, :2], axis=0).T).sum()))
            cols["min_clearance"].append(float(c.min()))
            cols["v"].append(s[:, 3].astype(np.float32))
            cols["D"].append(s[:, 4].astype(np.float32))
            cols["delta"].append(s[:, 5].astype(np.float32))
            cols["clearance"].append(c.astype(np.float32))
            if m is maze:
                cols["xy"].append(s[:, :2].astype(np.float32))
            cols["u_D"].append(a[:, 0].astype(np.float32))
            cols["u_delta"].append(a[:, 1].astype(np.float32))
        if not cols["lengths"]:
            raise ValueError("no episodes")
        per_ep = {k: np.asarray(cols[k]) for k in ("lengths", "travelled", "min_clearance")}
        cols["xy"].append(np.zeros((0, 2), np.float32))
        per_step = {k: np.concatenate(cols[k]) for k in ("v", "D", "delta", "clearance", "xy", "u_D",
                                                         "u_delta")}
        return cls(**per_ep, **per_step)

    @property
    def episodes(self) -> int:
        return len(self.lengths)

    @property
    def steps(self) -> int:
        return int(self.lengths.sum())

    def summary(self, title: str = "dataset", report: dict | None = None) -> str:
        """A plain-text report; ``report`` is the generator's drop report (GenerationReport.as_dict)."""
        L = self.lengths
        windows = np.maximum(L - CHUNK, 0)
        lines = [
            f"{title}",
            f"episodes {self.episodes}, steps {self.steps:,} ({self.steps * dynamics.DT / 60:.1f} min "
            f"of driving at {1 / dynamics.DT:.0f} Hz)",
            f"episode length [steps]: {_pct(L, '.0f')}; mean {L.mean():.1f}",
            f"  episodes longer than {CHUNK} steps (usable for {CHUNK}-action chunks): "
            f"{(L > CHUNK).sum()} ({100 * (L > CHUNK).mean():.1f} %); training windows: {windows.sum():,}",
            f"distance driven per episode [m]: {_pct(self.travelled, '.2f')}",
            "",
            _block("speed v [m/s]", self.v, np.arange(0.0, 4.01, 0.4)),
            _block("throttle D", self.D, np.linspace(-1.0, 1.0, 11)),
            _block("steering delta [rad]", self.delta, np.linspace(-0.4, 0.4, 9)),
            _block("action u_D [1/s]", self.u_D, np.linspace(-10.0, 10.0, 11),
                   limit=dynamics.ACTION_HIGH[0]),
            _block("action u_delta [rad/s]", self.u_delta, np.linspace(-2.0, 2.0, 11),
                   limit=dynamics.ACTION_HIGH[1]),
            _block("clearance to walls, per step [m]", self.clearance,
                   np.array([0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.9])),
            f"smallest clearance per episode [m]: {_pct(self.min_clearance, '.3f')}; "
            f"episodes below 0.05 m: {(self.min_clearance < 0.05).sum()}",
        ]
        if report:
            lines += ["", f"generator: {report.get('attempts', '?')} attempts, "
                      f"{report.get('kept', '?')} kept, drop rate {100 * report.get('drop_rate', 0.0):.2f} %"]
            dropped = report.get("dropped") or {}
            if dropped:
                lines.append("  dropped: " + ", ".join(f"{k} {v}" for k, v in sorted(dropped.items())))
                by = report.get("dropped_by_start") or {}
                lines.append("  by start: " + ", ".join(f"{k} {v}" for k, v in sorted(by.items())))
            else:
                lines.append("  dropped: none")
            if "wall_time_s" in report:
                lines.append(f"  wall time {report['wall_time_s']:.1f} s "
                             f"({report.get('steps', self.steps) / max(report['wall_time_s'], 1e-9):,.0f} "
                             f"kept steps/s, writing included)")
        return "\n".join(lines) + "\n"

    def plot(self, path: str | Path, maze: Maze, title: str = "dataset") -> Path:
        """Save a 2 x 4 figure of histograms and the map coverage as PNG; returns the path."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        path = Path(path)
        fig, axs = plt.subplots(2, 4, figsize=(18, 8))
        ax = axs[0, 0]
        ax.hist(self.lengths, bins=40, color="tab:blue")
        ax.axvline(CHUNK + 0.5, color="k", ls="--", lw=1, label=f"{CHUNK}-step chunk")
        ax.set(title="episode length", xlabel="steps", ylabel="episodes")
        ax.legend()
        for ax, data, name, bins in (
                (axs[0, 1], self.v, "speed v [m/s]", np.linspace(0, 4, 41)),
                (axs[0, 2], self.delta, "steering angle delta [rad]", np.linspace(-0.4, 0.4, 41)),
                (axs[0, 3], self.D, "throttle D", np.linspace(-1, 1, 41)),
                (axs[1, 0], self.u_D, "action u_D [1/s]", np.linspace(-10, 10, 41)),
                (axs[1, 1], self.u_delta, "action u_delta [rad/s]", np.linspace(-2, 2, 41))):
            ax.hist(data, bins=bins, color="tab:blue")
            ax.set(title=name, ylabel="steps")
            ax.set_yscale("log")
        ax = axs[1, 2]
        ax.hist(self.clearance, bins=np.linspace(0, 0.45, 46), color="tab:orange", label="every step")
        ax.hist(self.min_clearance, bins=np.linspace(0, 0.45, 46), color="tab:red", alpha=0.7,
                label="episode minimum")
        ax.set(title="footprint clearance to walls [m]", ylabel="count")
        ax.set_yscale("log")
        ax.legend()
        ax = axs[1, 3]
        xmin, xmax, ymin, ymax = maze.bounds
        h, w = maze.shape
        k = int(10 / maze.cell_size) or 1
        H, _, _ = np.histogram2d(self.xy[:, 1], self.xy[:, 0], bins=(h * k, w * k),
                                 range=((ymin, ymax), (xmin, xmax)))
        H = np.where(np.kron(maze.grid, np.ones((k, k)))[::-1] > 0, np.nan, H)
        im = ax.imshow(np.log10(1 + H), origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="viridis")
        ax.imshow(np.ma.masked_equal(maze.grid, 0), cmap="gray_r", vmin=0, vmax=1,
                  extent=(xmin, xmax, ymin, ymax), alpha=0.9)
        fig.colorbar(im, ax=ax, label="log10(1 + steps)")
        ax.set(title="where the data lies")
        fig.suptitle(f"{title}: {self.episodes} episodes, {self.steps:,} steps")
        fig.tight_layout()
        fig.savefig(path, dpi=80)
        plt.close(fig)
        return path


def _pct(x: np.ndarray, fmt: str) -> str:
    p = np.percentile(x, [0, 5, 50, 95, 100])
    return ", ".join(f"{name} {format(v, fmt)}" for name, v in zip(("min", "p5", "median", "p95", "max"), p))


def _block(name: str, x: np.ndarray, edges: np.ndarray, limit: float | None = None) -> str:
    """A text histogram: one line per bin with a bar and the share of samples."""
    x = np.asarray(x, dtype=np.float64)
    counts, _ = np.histogram(np.clip(x, edges[0], edges[-1]), bins=edges)
    share = counts / max(len(x), 1)
    head = f"{name}: mean {x.mean():.3f}, std {x.std():.3f}, {_pct(x, '.3f')}"
    if limit is not None:
        head += f"; at the limit +-{limit:g}: {100 * (np.abs(x) >= limit - 1e-6).mean():.1f} %"
    rows = [head]
    for lo, hi, s in zip(edges[:-1], edges[1:], share):
        rows.append(f"  [{lo:6.2f}, {hi:6.2f})  {'#' * int(round(40 * s)):<40s} {100 * s:5.1f} %")
    return "\n".join(rows)


def dataset_stats(dataset) -> tuple[DatasetStats, Maze, dict]:
    """Statistics of a loaded Minari car dataset; also its maze and the generator metadata."""
    from .dataset import dataset_mazes

    meta = dataset.storage.metadata.get("ditree") or {}
    maze, mazes = dataset_mazes(dataset, CAR.cell_size)
    stats = DatasetStats.from_episodes(((ep.observations["state"], ep.actions, m)
                                        for ep, m in zip(dataset.iterate_episodes(), mazes)), maze)
    return stats, maze, meta


def write_report(stats: DatasetStats, maze: Maze, out_dir: str | Path, title: str,
                 report: dict | None = None) -> tuple[Path, Path]:
    """Write ``stats.txt`` and ``stats.png`` into ``out_dir``; returns both paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    txt = out / "stats.txt"
    txt.write_text(stats.summary(title, report))
    png = stats.plot(out / "stats.png", maze, title)
    return txt, png
