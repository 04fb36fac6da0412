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
from ..registration import CAR_MAX_STEPS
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


def _load_map(name: str) -> Maze:
    from ..car.robot import CAR

    try:
        return Maze.load(name, cell_size=CAR.cell_size, name=Path(name).stem)
    except MapError as exc:
        from ..maze import builtin_map_names

        raise CliError(f"unknown or invalid map {name!r}: {exc}. Built-in maps: "
                       f"{', '.join(builtin_map_names())}") from None


def run_car(args: argparse.Namespace) -> int:
    """``ditree-dataset car``: the car spec's expert hook."""
    from tqdm import tqdm

    from . import dataset as ds
    from .car_expert import CarExpertConfig, GenerationReport, generate, plan_episode
    from .stats import DatasetStats, write_report

    if args.max_steps > CAR_MAX_STEPS:
        raise CliError(f"--max-steps {args.max_steps} exceeds the env's time limit of {CAR_MAX_STEPS} steps")
    maze = _load_map(args.map)
    map_name = args.map if Path(args.map).suffix == "" else str(Path(args.map).resolve())
    dataset_id = args.dataset_id or ds.default_car_dataset_id(map_name)
    try:
        ds.validate_dataset_id(dataset_id)
    except ds.DatasetError as exc:
        raise CliError(str(exc)) from None
    final = ds.datasets_root() / dataset_id
    if final.exists() and not args.force:
        raise CliError(f"dataset {dataset_id!r} already exists at {final}; pass --force to overwrite it")

    config = CarExpertConfig()
    try:  # a map without start/goal pairs far enough apart fails here, before anything runs
        plan_episode(maze, config, args.seed, 0, args.max_steps)
    except MapError as exc:
        raise CliError(str(exc)) from None
    report = GenerationReport()
    bar = tqdm(total=args.episodes, unit="ep", disable=args.no_progress, dynamic_ncols=True,
               desc="car expert")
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
    stats_holder: dict = {}

    def extra() -> dict:
        stats_holder["report"] = {**report.as_dict(), "wall_time_s": time.perf_counter() - t0}
        return {"generator": "ditree_envs.experts.car_expert", "robot": "car", "map_name": map_name,
                "seed": args.seed, "episodes": args.episodes, "max_steps": args.max_steps,
                "batch_size": args.batch_size, "config": asdict(config), "report": stats_holder["report"]}

    def finalize(folder: Path) -> None:
        stats = DatasetStats.from_episodes(collected, maze)
        stats_holder["stats"] = stats
        write_report(stats, maze, folder / "stats", dataset_id, stats_holder["report"])

    try:
        path = ds.write_dataset(
            dataset_id, ds.car_batches(episodes(), maze, map_name), ds.car_env_spec(map_name),
            force=args.force, algorithm_name="ditree car expert: grid Dijkstra + pure pursuit",
            description=(f"{args.episodes} expert CarMaze episodes on {map_name}, seed {args.seed}: "
                         "grid shortest path, rounded and offset reference, pure pursuit with a "
                         "curvature speed profile and OU action noise (ditree_envs/experts)."),
            extra_metadata=extra, finalize=finalize)
    except (ds.DatasetError, RuntimeError) as exc:
        raise CliError(str(exc)) from None
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    stats = stats_holder["stats"]
    rep = stats_holder["report"]
    rep["wall_time_s"] = wall
    text = stats.summary(dataset_id, rep)
    (path / "stats" / "stats.txt").write_text(text)
    if args.stats_dir is not None:
        write_report(stats, maze, args.stats_dir, dataset_id, rep)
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
