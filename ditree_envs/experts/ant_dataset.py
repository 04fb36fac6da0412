"""The ant expert's data: Minari episodes, dataset statistics and the dataset writer.

:func:`generate_ant_dataset` simulates episodes (:mod:`ditree_envs.experts.ant_rollout`) and
writes them through :func:`ditree_envs.experts.dataset.write_dataset`, with its id and env-spec
helpers.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..ant.robot import ANT, DT, NQ, AntRobot
from ..maze import Maze
from ..registration import ANT_MAX_STEPS
from ..scenarios import TRAIN_MAP
from . import dataset as ds
from .ant_gait import GaitParams
from .ant_rollout import AntEpisode, AntExpertConfig, AntReport, generate, plan_episode

CHUNK = 16   # the ant's action chunk (pred_horizon): an episode of T steps gives T - 16 + 1 windows


def ant_episode_buffer(ep: AntEpisode, maze: Maze, index: int, cut_margin: int):
    """The Minari :class:`EpisodeBuffer` of an episode's clean part, observed as AntMazeEnv does.

    ``rewards`` are 0 except 1 on the step that reaches the goal (``success_radius``), which also
    terminates; a cut (collision or flip) or timed-out episode ends truncated instead. ``infos``
    mirror the env's keys (T+1 rows): ``success`` (True on the last row of a success),
    ``collision`` and ``flipped`` (never True: the invalid states are cut), ``distance_to_goal``.
    """
    from minari.data_collector import EpisodeBuffer

    s, a = ep.clean(cut_margin)
    T = len(a)
    success = np.zeros(T + 1, dtype=bool)
    rewards = np.zeros(T)
    terminations = np.zeros(T, dtype=bool)
    truncations = np.zeros(T, dtype=bool)
    if ep.outcome == "success":
        success[-1] = True
        rewards[-1] = 1.0
        terminations[-1] = True
    else:
        truncations[-1] = True
    obs = {"observation": s[:, 2:].copy(), "achieved_goal": s[:, :2].copy(),
           "desired_goal": np.tile(ep.goal, (T + 1, 1)),
           "local_map": ANT.local_map(maze, s).astype(np.float32)}
    infos = {"success": success, "collision": np.zeros(T + 1, dtype=bool),
             "flipped": np.zeros(T + 1, dtype=bool),
             "distance_to_goal": np.hypot(s[:, 0] - ep.goal[0], s[:, 1] - ep.goal[1])}
    options = {"start_cell": np.array(ep.plan.start_cell), "goal_cell": np.array(ep.plan.goal_cell),
               "start_heading_deg": float(ep.plan.heading_deg)}
    return EpisodeBuffer(id=index, seed=ep.plan.seed, options=options, observations=obs,
                         actions=a.astype(np.float32), rewards=rewards, terminations=terminations,
                         truncations=truncations, infos=infos)


def ant_episode_metadata(ep: AntEpisode, map_name: str, cut_margin: int) -> dict:
    """Flat episode attributes: map, attempt, outcome, steps simulated and kept, the cell path."""
    kept = len(ep.clean(cut_margin)[1])
    return {"map_name": map_name, "attempt": int(ep.plan.attempt), "outcome": ep.outcome,
            "cut": bool(ep.outcome in ("collision", "flip")), "simulated_steps": int(ep.steps),
            "kept_steps": int(kept), "replans": int(ep.replans),
            "path_cells": np.asarray(ep.plan.path_cells), "goal_xy": np.asarray(ep.goal, dtype=np.float64),
            "start_heading_deg": float(ep.plan.heading_deg), "phase0": float(ep.plan.phase0)}


@dataclass
class AntDatasetStats:
    """Per-episode and per-step arrays of an ant dataset (per-step ones float32)."""

    lengths: np.ndarray     # [E] kept steps per episode
    outcomes: list          # [E] "success", "collision" / "flip" (cut) or "timeout"
    speed: np.ndarray       # per state row after the first: planar torso speed [m/s]
    z: np.ndarray           # torso height [m]
    up: np.ndarray          # world-z of the torso's up axis
    xy: np.ndarray          # [N, 2]
    actions: np.ndarray     # [N, 8]

    @classmethod
    def from_episodes(cls, episodes) -> AntDatasetStats:
        """Collect from ``(states[T+1, 29], actions[T, 8], outcome)`` triples, or quadruples whose
        fourth item says whether the episode is on the map the coverage panel draws (episodes on
        generated maps count everywhere else but not in ``xy``)."""
        L, out, v, z, up, xy, act = [], [], [], [], [], [], []
        for states, actions, outcome, *on_map in episodes:
            s = np.asarray(states, dtype=np.float64)
            L.append(len(actions))
            out.append(outcome)
            v.append(np.hypot(s[1:, NQ], s[1:, NQ + 1]).astype(np.float32))
            z.append(s[:, 2].astype(np.float32))
            up.append(AntRobot.up_z(s).astype(np.float32))
            if not on_map or on_map[0]:
                xy.append(s[:, :2].astype(np.float32))
            act.append(np.asarray(actions, dtype=np.float32))
        if not L:
            raise ValueError("no episodes")
        return cls(np.asarray(L), out, np.concatenate(v), np.concatenate(z), np.concatenate(up),
                   np.concatenate(xy) if xy else np.zeros((0, 2), np.float32), np.concatenate(act))

    @property
    def steps(self) -> int:
        return int(self.lengths.sum())

    def summary(self, title: str = "dataset", report: dict | None = None) -> str:
        """A plain-text report; ``report`` is the generator's :meth:`AntReport.as_dict`."""
        L = self.lengths
        n = len(L)
        c = Counter(self.outcomes)
        windows = np.maximum(L - CHUNK + 1, 0)
        sat = np.abs(self.actions) >= 1.0 - 1e-6
        lines = [
            title,
            f"episodes {n}, steps {self.steps:,} ({self.steps * DT / 60:.1f} min of walking at "
            f"{1 / DT:.0f} Hz)",
            f"  reached the goal {c['success']} ({100 * c['success'] / n:.1f} %), cut before a wall "
            f"{c['collision']}, cut before a flip {c['flip']}, timed out {c['timeout']}",
            f"episode length [steps]: {_pct(L, '.0f')}; mean {L.mean():.1f}; {CHUNK}-action "
            f"windows: {windows.sum():,}",
            _block("planar torso speed [m/s]", self.speed, np.arange(0.0, 4.01, 0.5)),
            _block("torso height z [m]", self.z, np.arange(0.2, 1.21, 0.1)),
            f"torso up-axis z: {_pct(self.up, '.3f')}",
            f"actions: mean {self.actions.mean():.3f}, std {self.actions.std():.3f}; at the limit +-1: "
            f"{100 * sat.mean():.1f} % (per actuator: "
            + ", ".join(f"{100 * v:.0f}" for v in sat.mean(axis=0)) + " %)",
        ]
        if report:
            lines += ["", f"generator: {report['attempts']} episodes simulated, {report['kept']} kept "
                      f"({report['cut']} of them cut), {report['steps']:,} kept steps",
                      f"  expert success {100 * report['success_rate']:.1f} %, flip "
                      f"{100 * report['flip_rate']:.1f} %, wall collision "
                      f"{100 * report['collision_rate']:.1f} %, timeout {100 * report['timeout_rate']:.1f} %",
                      f"  speed: mean torso {report['mean_planar_speed']:.2f} m/s, along the cell path "
                      f"{report['mean_path_speed']:.2f} m/s (successes); "
                      f"{report['mean_success_steps']:.0f} steps to the goal on average",
                      "  dropped: " + (", ".join(f"{k} {v}" for k, v in sorted(report["dropped"].items()))
                                       or "none")]
            if "wall_time_s" in report:
                lines.append(f"  wall time {report['wall_time_s']:.1f} s "
                             f"({report['steps'] / max(report['wall_time_s'], 1e-9):,.0f} kept steps/s, "
                             f"writing included)")
        return "\n".join(lines) + "\n"

    def plot(self, path: str | Path, maze: Maze, title: str = "dataset") -> Path:
        """Save a 2 x 3 figure (lengths, speed, height, actions, up axis, coverage) as PNG."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        path = Path(path)
        fig, axs = plt.subplots(2, 3, figsize=(15, 8))
        axs[0, 0].hist(self.lengths, bins=40, color="tab:blue")
        axs[0, 0].set(title="episode length", xlabel="steps", ylabel="episodes")
        axs[0, 1].hist(self.speed, bins=np.linspace(0, 4, 41), color="tab:blue")
        axs[0, 1].set(title="planar torso speed [m/s]", ylabel="steps")
        axs[0, 2].hist(self.z, bins=np.linspace(0.2, 1.2, 41), color="tab:blue")
        axs[0, 2].set(title="torso height [m]", ylabel="steps")
        axs[1, 0].hist(self.actions.ravel(), bins=np.linspace(-1, 1, 41), color="tab:green")
        axs[1, 0].set(title="actions (all actuators)", ylabel="values")
        axs[1, 1].hist(self.up, bins=np.linspace(0, 1, 41), color="tab:orange")
        axs[1, 1].set(title="torso up-axis z", ylabel="steps")
        for ax in axs.flat[1:5]:
            ax.set_yscale("log")
        ax = axs[1, 2]
        xmin, xmax, ymin, ymax = maze.bounds
        h, w = maze.shape
        k = 4
        H, _, _ = np.histogram2d(self.xy[:, 1], self.xy[:, 0], bins=(h * k, w * k),
                                 range=((ymin, ymax), (xmin, xmax)))
        H = np.where(np.kron(maze.grid, np.ones((k, k)))[::-1] > 0, np.nan, H)
        im = ax.imshow(np.log10(1 + H), origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="viridis")
        ax.imshow(np.ma.masked_equal(maze.grid, 0), cmap="gray_r", vmin=0, vmax=1,
                  extent=(xmin, xmax, ymin, ymax), alpha=0.9)
        fig.colorbar(im, ax=ax, label="log10(1 + steps)")
        ax.set(title=f"where the data lies on {maze.name}")
        fig.suptitle(f"{title}: {len(self.lengths)} episodes, {self.steps:,} steps")
        fig.tight_layout()
        fig.savefig(path, dpi=80)
        plt.close(fig)
        return path

    def write(self, out_dir: str | Path, maze: Maze, title: str, report: dict | None = None
              ) -> tuple[Path, Path]:
        """Write ``stats.txt`` and ``stats.png`` into ``out_dir``; returns both paths."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        txt = out / "stats.txt"
        txt.write_text(self.summary(title, report))
        return txt, self.plot(out / "stats.png", maze, title)


def generate_ant_dataset(episodes: int, seed: int = 0, dataset_id: str | None = None,
                         force: bool = False, noise: float = 0.2, map_name: str = TRAIN_MAP,
                         max_steps: int = ANT_MAX_STEPS, batch_size: int = 64,
                         stats_dir: str | Path | None = None, progress: bool = False,
                         params: GaitParams | None = None,
                         config: AntExpertConfig | None = None, maps: list[dict] | None = None,
                         generated: dict | None = None, env=None) -> tuple[Path, str]:
    """Simulate expert episodes and write them as a Minari dataset (all or nothing).

    Args:
        episodes: episodes to write (successes, timeouts and the clean parts of cut episodes).
        seed: master seed; the same seed gives the same dataset for any ``batch_size``.
        dataset_id: Minari id; default :func:`~ditree_envs.experts.dataset.default_dataset_id` of the map.
        force: replace an existing dataset with this id.
        noise: action noise std (0.2 as D4RL/Minari; overrides ``config.action_noise``).
        map_name: built-in map name or CSV path (the training maze by default).
        max_steps: steps before an episode is cut as a timeout (the env's limit by default).
        batch_size: episodes simulated in lock-step.
        stats_dir: also write ``stats.txt`` / ``stats.png`` here.
        progress: show a progress bar.
        params, config: gait (default: the shipped tuned file) and the rest.
        maps: the episodes spread over several maps, as ``ditree-dataset``'s map plan gives them
            (``[{"maze", "name", "episodes", "seed", "spec"}]``, ``spec`` the
            :class:`~ditree_envs.procedural.MapSpec` of a generated map or None for ``map_name``);
            their episodes must add up to ``episodes``. Default: every episode on ``map_name``.
            An episode on a generated map records ``map_family``, ``map_seed`` and ``map_index``
            (the training loader regenerates its map from them).
        generated: stored under the dataset's ``"ditree"`` metadata as ``generated_maps``.
        env: the env spec stored for ``recover_environment()`` (default: ``map_name``'s env).

    Returns:
        The dataset's folder and the statistics text (also in ``<folder>/stats/stats.txt``).

    Raises:
        DatasetError: a bad id; DatasetExistsError: it exists and ``force`` is False;
        ValueError: bad arguments or map; RuntimeError: too many dropped episodes.
    """
    if max_steps > ANT_MAX_STEPS:
        raise ValueError(f"max_steps {max_steps} exceeds the env's time limit of {ANT_MAX_STEPS} steps")
    maze = Maze.load(map_name, cell_size=ANT.cell_size, name=Path(map_name).stem)
    if Path(map_name).suffix:
        map_name = str(Path(map_name).resolve())
    if maps is None:
        maps = [{"maze": maze, "name": map_name, "episodes": episodes, "seed": seed, "spec": None}]
    if sum(m["episodes"] for m in maps) != episodes:
        raise ValueError(f"the maps' episodes add up to {sum(m['episodes'] for m in maps)}, not {episodes}")
    dataset_id = dataset_id or ds.default_dataset_id("ant", map_name)
    ds.validate_dataset_id(dataset_id)
    final = ds.datasets_root() / dataset_id
    if final.exists() and not force:
        raise ds.DatasetExistsError(f"dataset {dataset_id!r} already exists at {final}; "
                                    f"pass --force (force=True) to overwrite it")
    params = params or GaitParams.load()
    config = replace(config or AntExpertConfig(), action_noise=float(noise))
    for m in maps:   # a map without start/goal pairs fails here, before anything is simulated
        plan_episode(m["maze"], config, m["seed"], 0, max_steps)
    report = AntReport()
    collected: list = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, unit="ep", dynamic_ncols=True, desc="ant expert")
    t0 = time.perf_counter()

    def batches():
        index = 0
        for m in maps:
            part = AntReport()
            extra_meta = ds.generated_map_metadata(m["spec"])
            for batch in generate(m["maze"], m["episodes"], m["seed"], params, config, max_steps,
                                  batch_size, report=part):
                out = []
                for ep in batch:
                    s, a = ep.clean(config.cut_margin)
                    collected.append((s, a, ep.outcome, m["spec"] is None))
                    out.append((ant_episode_buffer(ep, m["maze"], index, config.cut_margin),
                                {**ant_episode_metadata(ep, m["name"], config.cut_margin), **extra_meta}))
                    index += 1
                if bar is not None:
                    bar.update(len(out))
                    bar.set_postfix(success=f"{part.rate('success'):.2f}", flip=f"{part.rate('flip'):.2f}",
                                    refresh=False)
                yield out
            report.merge(part)

    holder: dict = {}

    def extra() -> dict:
        holder["report"] = {**report.as_dict(), "wall_time_s": time.perf_counter() - t0}
        meta = {"generator": "ditree_envs.experts.ant_expert", "robot": "ant", "map_name": map_name,
                "seed": seed, "episodes": episodes, "max_steps": max_steps, "batch_size": batch_size,
                "config": asdict(config), "params": asdict(params), "report": holder["report"]}
        if generated is not None:
            meta["generated_maps"] = generated
        return meta

    def finalize(folder: Path) -> None:
        holder["stats"] = AntDatasetStats.from_episodes(collected)
        holder["stats"].write(folder / "stats", maze, dataset_id, holder["report"])

    n_generated = sum(m["spec"] is not None for m in maps)
    where = map_name if not n_generated else f"{n_generated} generated maps and {map_name}"
    try:
        path = ds.write_dataset(
            dataset_id, batches(), env or ds.env_spec("AntMaze", map_name), force=force,
            algorithm_name="ditree ant expert: cell-path waypoints + CPG trot with PD",
            description=(f"{episodes} expert AntMaze episodes on {where}, seed {seed}, action noise "
                         f"{noise}: BFS cell path with noisy waypoints, a CPG trot gait with joint PD "
                         "steered in the torso's yaw frame (ditree_envs/experts/ant_expert.py); "
                         "episodes end within "
                         f"{config.success_radius} m of the goal or are cut {config.cut_margin} steps "
                         "before a wall contact or a flip."),
            extra_metadata=extra, finalize=finalize)
    finally:
        if bar is not None:
            bar.close()
    rep = {**holder["report"], "wall_time_s": time.perf_counter() - t0}
    text = holder["stats"].summary(dataset_id, rep)
    (path / "stats" / "stats.txt").write_text(text)
    if stats_dir is not None:
        holder["stats"].write(stats_dir, maze, dataset_id, rep)
    return path, text


def _pct(x: np.ndarray, fmt: str) -> str:
    p = np.percentile(x, [0, 5, 50, 95, 100])
    return ", ".join(f"{name} {format(v, fmt)}" for name, v in zip(("min", "p5", "median", "p95", "max"), p))


def _block(name: str, x: np.ndarray, edges: np.ndarray) -> str:
    """A text histogram: one line per bin with a bar and the share of samples."""
    x = np.asarray(x, dtype=np.float64)
    counts, _ = np.histogram(np.clip(x, edges[0], edges[-1]), bins=edges)
    share = counts / max(len(x), 1)
    rows = [f"{name}: mean {x.mean():.3f}, std {x.std():.3f}, {_pct(x, '.3f')}"]
    for lo, hi, s in zip(edges[:-1], edges[1:], share):
        rows.append(f"  [{lo:5.2f}, {hi:5.2f})  {'#' * int(round(40 * s)):<40s} {100 * s:5.1f} %")
    return "\n".join(rows)
