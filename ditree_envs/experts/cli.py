"""``ditree-dataset``: write expert datasets for the learned sampler, and report on them.

Usage::

    ditree-dataset car --episodes 3000 --seed 0            # -> ditree/carmaze-train-expert-v0
    ditree-dataset car --episodes 50 --seed 1 --dataset-id me/car-small-v0 --force
    ditree-dataset ant --episodes 500 --seed 0            # -> ditree/antmaze-train-expert-v0
    ditree-dataset stats ditree/carmaze-train-expert-v0 [--stats-dir DIR]

One subcommand per registered robot with an expert generator (``car``, ``ant``): the robot's
:attr:`~ditree_envs.robots.RobotSpec.expert` names its generator, help line, default episode
length and own flags, and gets the shared generation arguments, so another robot needs no edit
here, only an ``expert`` in its registry entry. Datasets go
to ``$MINARI_DATASETS_PATH`` (default
``~/.minari/datasets``) and load with ``minari.load_dataset(id)``. The statistics (``stats.txt``
and ``stats.png``) are written into the dataset's folder, and also into ``--stats-dir`` if given.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from ..maze import MapError, Maze
from ..robots import get_robot, resolve, robot_names
from ..scenarios import TRAIN_MAP


class CliError(Exception):
    """An error the CLI reports in one line (exit status 1)."""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def _add_generation_args(p: argparse.ArgumentParser, robot: str, default_map: str,
                         default_max_steps: int) -> None:
    p.add_argument("--episodes", type=_positive_int, required=True, help="successful episodes to write")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--map", default=default_map,
                   help=f"built-in map name or CSV path (default {default_map}, the training maze)")
    p.add_argument("--dataset-id", default=None,
                   help=f"Minari id (namespace/)name-vN (default ditree/{robot}maze-train-expert-v0 "
                        f"on the training maze)")
    p.add_argument("--force", action="store_true", help="overwrite an existing dataset with this id")
    p.add_argument("--stats-dir", type=Path, default=None,
                   help="also write stats.txt and stats.png here")
    p.add_argument("--max-steps", type=_positive_int, default=default_max_steps,
                   help=f"drop episodes not at the goal after this many steps (default {default_max_steps})")
    p.add_argument("--batch-size", type=_positive_int, default=512, help="episodes simulated in lock-step")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _load_map(name: str, cell_size: float = 1.0) -> Maze:
    try:
        return Maze.load(name, cell_size=cell_size, name=Path(name).stem)
    except MapError as exc:
        from ..maze import builtin_map_names

        raise CliError(f"unknown or invalid map {name!r}: {exc}. Built-in maps: "
                       f"{', '.join(builtin_map_names())}") from None


def run_car(args: argparse.Namespace) -> int:
    """``ditree-dataset car``: the car spec's expert hook."""
    from . import dataset as ds
    from .car_expert import CarExpertConfig, generate, plan_episode
    from .stats import DatasetStats, write_report

    def summarize(collected, maze, folder, dataset_id, report):
        stats = DatasetStats.from_episodes(collected, maze)
        write_report(stats, maze, folder / "stats", dataset_id, report)
        return (lambda rep: stats.summary(dataset_id, rep)), lambda d: write_report(stats, maze, d,
                                                                                      dataset_id, report)

    return write_expert_dataset(
        args, "car", CarExpertConfig(), plan_episode, generate, ds.car_episode_buffer,
        ds.car_episode_metadata, summarize, generator="ditree_envs.experts.car_expert",
        algorithm_name="ditree car expert: grid Dijkstra + pure pursuit",
        description=("expert CarMaze episodes on {map}, seed {seed}: grid shortest path, rounded and "
                     "offset reference, pure pursuit with a curvature speed profile and OU action noise "
                     "(ditree_envs/experts)."))


def run_point(args: argparse.Namespace) -> int:
    """``ditree-dataset point``: the point spec's expert hook."""
    from . import dataset as ds
    from .point_expert import PointExpertConfig, generate, plan_episode

    def summarize(collected, maze, folder, dataset_id, report):
        def text(rep: dict) -> str:
            return point_summary(collected, maze, dataset_id, rep)

        def write(d: Path) -> None:
            d.mkdir(parents=True, exist_ok=True)
            (d / "stats.txt").write_text(text(report))
        write(folder / "stats")
        return text, write

    return write_expert_dataset(
        args, "point", PointExpertConfig(), plan_episode, generate, ds.point_episode_buffer,
        ds.point_episode_metadata, summarize, generator="ditree_envs.experts.point_expert",
        algorithm_name="ditree point expert: grid Dijkstra + velocity tracking",
        description=("expert PointMaze episodes on {map}, seed {seed}: grid shortest path, rounded and "
                     "offset reference, a carrot velocity set-point with a curvature speed profile, "
                     "a velocity loop and OU force noise (ditree_envs/experts/point_expert.py)."))


def point_summary(collected, maze: Maze, dataset_id: str, report: dict) -> str:
    """A plain-text report of point episodes ``(states[T+1, 4], actions[T, 2])``."""
    import numpy as np

    from ..point.robot import POINT

    lengths = np.array([len(a) for _, a in collected])
    speed = np.concatenate([np.hypot(s[:, 2], s[:, 3]) for s, _ in collected])
    travelled = np.array([np.hypot(*np.diff(s[:, :2], axis=0).T).sum() for s, _ in collected])
    clear = np.array([POINT.clearance(maze, s).min() for s, _ in collected])
    force = np.concatenate([np.abs(a).ravel() for _, a in collected])
    return (f"{dataset_id}: {len(lengths)} episodes, {int(lengths.sum())} steps on {maze.name}\n"
            f"  steps per episode: median {np.median(lengths):.0f}, 5-95 % {np.percentile(lengths, 5):.0f}-"
            f"{np.percentile(lengths, 95):.0f}\n"
            f"  travelled: median {np.median(travelled):.1f} m, total {travelled.sum():.0f} m\n"
            f"  speed: median {np.median(speed):.2f} m/s, 95 % {np.percentile(speed, 95):.2f} m/s\n"
            f"  |force|: median {np.median(force):.2f}, at the limit {np.mean(force >= 0.999) * 100:.1f} %\n"
            f"  min clearance per episode: median {np.median(clear):.3f} m, worst {clear.min():.3f} m\n"
            f"  attempts {report['attempts']}, dropped {dict(report['dropped'])}\n")


def write_expert_dataset(args: argparse.Namespace, robot: str, config, plan_episode, generate, buffer,
                         metadata, summarize, *, generator: str, algorithm_name: str,
                         description: str) -> int:
    """What ``ditree-dataset <robot>`` does for an expert that simulates batches of episodes on a
    map: check the arguments, generate, write the Minari dataset atomically, report.
    ``summarize(collected, maze, folder, dataset_id, report) -> (text(report), write_to(dir))``
    writes the statistics into the dataset's folder and returns how to print and copy them;
    ``description`` is formatted with ``episodes``, ``map`` and ``seed``."""
    from tqdm import tqdm

    from . import dataset as ds
    from .car_expert import GenerationReport

    spec = get_robot(robot)
    if args.max_steps > spec.max_episode_steps:
        raise CliError(f"--max-steps {args.max_steps} exceeds the env's time limit of "
                       f"{spec.max_episode_steps} steps")
    maze = _load_map(args.map, spec.make_robot().cell_size)
    map_name = args.map if Path(args.map).suffix == "" else str(Path(args.map).resolve())
    dataset_id = args.dataset_id or ds.default_dataset_id(robot, map_name)
    try:
        ds.validate_dataset_id(dataset_id)
    except ds.DatasetError as exc:
        raise CliError(str(exc)) from None
    final = ds.datasets_root() / dataset_id
    if final.exists() and not args.force:
        raise CliError(f"dataset {dataset_id!r} already exists at {final}; pass --force to overwrite it")
    try:  # a map without start/goal pairs far enough apart fails here, before anything runs
        plan_episode(maze, config, args.seed, 0, args.max_steps)
    except MapError as exc:
        raise CliError(str(exc)) from None
    report = GenerationReport()
    bar = tqdm(total=args.episodes, unit="ep", disable=args.no_progress, dynamic_ncols=True,
               desc=f"{robot} expert")
    collected: list = []   # (states, actions) for the statistics
    drops = {"n": 0}

    def progress(status: str) -> None:
        if status == "success":
            if bar.n < bar.total:
                bar.update(1)
        else:
            drops["n"] += 1
            bar.set_postfix(dropped=drops["n"], refresh=False)

    def episodes():
        for batch in generate(maze, args.episodes, args.seed, config, max_steps=args.max_steps,
                              batch_size=args.batch_size, report=report, progress=progress):
            collected.extend((ep.states, ep.actions) for ep in batch)
            yield batch

    t0 = time.perf_counter()
    held: dict = {}

    def extra() -> dict:
        held["report"] = {**report.as_dict(), "wall_time_s": time.perf_counter() - t0}
        return {"generator": generator, "robot": robot, "map_name": map_name,
                "seed": args.seed, "episodes": args.episodes, "max_steps": args.max_steps,
                "batch_size": args.batch_size, "config": asdict(config), "report": held["report"]}

    def finalize(folder: Path) -> None:
        held["text"], held["write"] = summarize(collected, maze, folder, dataset_id, held["report"])

    try:
        path = ds.write_dataset(
            dataset_id, ds.episode_batches_to_buffers(episodes(), maze, map_name, buffer, metadata),
            ds.env_spec(spec.env_prefix, map_name), force=args.force, algorithm_name=algorithm_name,
            description=f"{args.episodes} " + description.format(map=map_name, seed=args.seed),
            extra_metadata=extra, finalize=finalize)
    except (ds.DatasetError, RuntimeError) as exc:
        raise CliError(str(exc)) from None
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    held["report"]["wall_time_s"] = wall
    text = held["text"](held["report"])
    (path / "stats" / "stats.txt").write_text(text)
    if args.stats_dir is not None:
        held["write"](args.stats_dir)
    print(text, end="")
    print(f"wrote {dataset_id} to {path} in {wall:.1f} s; statistics in {path / 'stats'}")
    return 0


def run_ant(args: argparse.Namespace) -> int:
    """``ditree-dataset ant``: the ant spec's expert hook."""
    from . import dataset as ds
    from .ant_expert import generate_ant_dataset

    try:
        path, text = generate_ant_dataset(
            args.episodes, seed=args.seed, dataset_id=args.dataset_id, force=args.force,
            noise=args.noise, map_name=args.map, max_steps=args.max_steps, batch_size=args.batch_size,
            stats_dir=args.stats_dir, progress=not args.no_progress)
    except (ds.DatasetError, ValueError, RuntimeError) as exc:
        raise CliError(str(exc)) from None
    print(text, end="")
    print(f"wrote {path.relative_to(ds.datasets_root())} to {path}; statistics in {path / 'stats'}")
    return 0


def add_ant_arguments(p: argparse.ArgumentParser) -> None:
    """The ant's own flags (the ant spec's ``expert.add_arguments``)."""
    p.add_argument("--noise", type=float, default=0.2,
                   help="action noise std (default 0.2, D4RL/Minari 'diverse'; 0 for none)")


def expert_robots() -> list[str]:
    """The registered robots with an expert generator (one subcommand each)."""
    return [r for r in robot_names() if get_robot(r).expert is not None]


def _run_stats(args: argparse.Namespace) -> int:
    import minari

    from . import dataset as ds
    from .stats import dataset_stats, write_report

    try:
        ds.validate_dataset_id(args.dataset_id)
        data = minari.load_dataset(args.dataset_id)
    except ds.DatasetError as exc:
        raise CliError(str(exc)) from None
    except FileNotFoundError:
        raise CliError(f"no dataset {args.dataset_id!r} under {ds.datasets_root()}") from None
    robot = (data.storage.metadata.get("ditree") or {}).get("robot", "car")
    if robot != "car":
        where = ds.dataset_dir(args.dataset_id) / "stats"
        raise CliError(f"{args.dataset_id} is a {robot!r} dataset; 'stats' reports on car datasets "
                       f"(the {robot} statistics were written to {where})")
    try:
        stats, maze, meta = dataset_stats(data)
    except (ValueError, MapError) as exc:
        raise CliError(f"{args.dataset_id}: {exc}") from None
    report = meta.get("report")
    print(stats.summary(args.dataset_id, report), end="")
    if args.stats_dir is not None:
        txt, png = write_report(stats, maze, args.stats_dir, args.dataset_id, report)
        print(f"wrote {txt} and {png}")
    return 0


def _remove_stale_temporaries() -> None:
    """Delete what a killed run left under the datasets root (hundreds of MB), and say so."""
    from . import dataset as ds

    removed = ds.remove_stale_temporaries()
    if removed:
        print(f"ditree-dataset: {ds.describe_removed(removed)}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ditree-dataset", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    robots = expert_robots()
    sub = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(robots) + ",stats}")
    for name in robots:
        expert = get_robot(name).expert
        p = sub.add_parser(name, help=expert.help)
        _add_generation_args(p, name, get_robot(name).train_map or TRAIN_MAP, expert.max_steps)
        if expert.add_arguments is not None:
            resolve(expert.add_arguments)(p)
        p.set_defaults(run=_lazy_run(expert.run))
    p = sub.add_parser("stats", help="print (and plot) the statistics of a dataset")
    p.add_argument("dataset_id")
    p.add_argument("--stats-dir", type=Path, default=None, help="write stats.txt and stats.png here")
    p.set_defaults(run=_run_stats)
    return parser


def _lazy_run(ref) -> Callable[[argparse.Namespace], int]:
    """The expert hook ``ref`` ("module:function"), imported when the subcommand runs."""
    def run(args: argparse.Namespace) -> int:
        return resolve(ref)(args)
    return run


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ditree-dataset``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        if args.command != "stats":
            _remove_stale_temporaries()
        return args.run(args)
    except CliError as exc:
        print(f"ditree-dataset {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("ditree-dataset: interrupted; nothing was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
