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
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, fields, replace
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
    p.add_argument("--expert", action="append", default=[], metavar="NAME=VALUE",
                   help="override one field of the expert's config (repeatable): a range as LOW:HIGH "
                        "(cruise_speed=2.8:3.6), a single number as VALUE; the names are the config's "
                        "fields (docs/dataset.md). The config used is stored in the dataset's metadata")
    g = p.add_argument_group("generated maps", "collect on maps of ditree_envs.procedural as well as "
                             "(--map-share) on --map; docs/dataset.md, 'On generated maps'")
    g.add_argument("--families", default=None, metavar="F1,F2,...",
                   help="map families to generate (maze, rooms, warehouse, forest, mixed); with "
                        "--map-seeds, seed A+i gives a map of family i mod k")
    g.add_argument("--map-seeds", default=None, metavar="A:B",
                   help="batch seeds A to B-1, one map each (training range 100000:2^32 only)")
    g.add_argument("--size", default=None, metavar="WxH",
                   help="size of every generated map (default: each side drawn from 12-31 cells)")
    g.add_argument("--map-share", type=float, default=0.0, metavar="F",
                   help="share of the episodes on --map (default 0: all on the generated maps)")


def expert_config(default, overrides: list[str], flags: dict[str, str] | None = None):
    """``default`` (an expert config dataclass) with ``--expert NAME=VALUE`` overrides applied: a
    range field takes ``LOW:HIGH`` (or one number, a range of one value), a count (an int, or an
    optional one that defaults to None) a whole number, any other field a number. ``flags`` names
    the fields a flag of their own sets (``{"action_noise": "--noise"}``), which ``--expert`` may
    not. The result goes through the config's own checks, so a bad range is named there."""
    current = {f.name: getattr(default, f.name) for f in fields(default)}
    changes = {}
    for item in overrides:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in current:
            raise CliError(f"--expert {item!r}: expected NAME=VALUE with NAME one of {', '.join(current)}")
        if name in (flags or {}):
            raise CliError(f"--expert {name}: set it with {flags[name]}")
        value = current[name]
        if isinstance(value, bool):
            raise CliError(f"--expert {name}: a flag, not settable here")
        kind = ("range" if isinstance(value, tuple)
                else "count" if isinstance(value, int) or value is None else "number")
        try:
            if kind == "range":
                parts = [float(v) for v in text.split(":")]
                if len(parts) not in (1, 2):
                    raise ValueError
                new = (parts[0], parts[-1])
            else:
                new = int(text) if kind == "count" else float(text)
        except ValueError:
            want = {"range": "LOW:HIGH (two numbers)", "count": "a whole number", "number": "a number"}
            raise CliError(f"--expert {name}={text!r}: expected {want[kind]}") from None
        if not all(math.isfinite(v) for v in (new if kind == "range" else (new,))):
            raise CliError(f"--expert {name}={text!r}: not a finite number")
        changes[name] = new
    try:
        return replace(default, **changes)
    except ValueError as exc:
        raise CliError(f"--expert: {exc}") from None


def _parse_seed_range(text: str) -> tuple[int, int]:
    """``"A:B"`` -> ``(A, B)``, checked against the seed ranges reserved for other purposes."""
    from ..procedural import GenerationError, check_training_seeds

    try:
        a, b = (int(v.replace("_", "")) for v in text.split(":"))
    except ValueError:
        raise CliError(f"--map-seeds {text!r}: expected A:B, two whole numbers (seeds A to B-1)") from None
    try:
        return check_training_seeds(a, b)
    except GenerationError as exc:
        raise CliError(f"--map-seeds: {exc}") from None


def map_plan(args: argparse.Namespace, robot: str, cell_size: float) -> list[dict]:
    """The maps of a run and how many episodes each gets: ``[{"maze", "name", "episodes", "seed",
    "spec"}]``. Without ``--families`` one entry, ``--map`` with every episode. With it, a share
    ``--map-share`` (rounded) on ``--map`` and the rest spread evenly over the generated maps
    (the first ones get one more when it does not divide), seed ``A + i`` giving map 0 of batch
    ``A + i``, of family ``i mod k``. A map's episodes draw from a master seed derived from
    ``(--seed, batch seed)``, so maps never share an episode's random numbers."""
    import numpy as np

    from ..procedural import GenerationError, check_family, generate_map, parse_size

    if args.families is None:
        if args.map_seeds is not None or args.size is not None or args.map_share:
            raise CliError("--map-seeds, --size and --map-share need --families")
        return [{"maze": _load_map(args.map, cell_size), "name": _map_name(args.map),
                 "episodes": args.episodes, "seed": args.seed, "spec": None}]
    if args.map_seeds is None:
        raise CliError("--families needs --map-seeds A:B (the batch seeds of the generated maps)")
    if not 0.0 <= args.map_share < 1.0:
        raise CliError(f"--map-share must be in [0, 1), got {args.map_share:g}")
    try:
        families = [check_family(f.strip()) for f in args.families.split(",") if f.strip()]
        size = parse_size(args.size)
    except GenerationError as exc:
        raise CliError(str(exc)) from None
    if not families:
        raise CliError("--families: give at least one family")
    low, high = _parse_seed_range(args.map_seeds)
    on_map = int(round(args.map_share * args.episodes))
    n_maps = high - low
    if args.episodes - on_map < n_maps:
        raise CliError(f"{args.episodes - on_map} episodes on generated maps cannot cover {n_maps} maps "
                       f"(--map-seeds {low}:{high}); ask for more episodes or fewer seeds")
    plan = []
    if on_map:
        plan.append({"maze": _load_map(args.map, cell_size), "name": _map_name(args.map),
                     "episodes": on_map, "seed": args.seed, "spec": None})
    base, extra = divmod(args.episodes - on_map, n_maps)
    for i, seed in enumerate(range(low, high)):
        try:
            maze, spec = generate_map(families[i % len(families)], seed, 0, size)
        except GenerationError as exc:
            raise CliError(str(exc)) from None
        master = int(np.random.SeedSequence([int(args.seed), seed]).generate_state(1)[0])
        plan.append({"maze": maze.scaled(cell_size), "name": spec.name, "episodes": base + (i < extra),
                     "seed": master, "spec": spec})
    return plan


def _map_name(name: str) -> str:
    return name if Path(name).suffix == "" else str(Path(name).resolve())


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
        stats = DatasetStats.from_episodes(collected, maze)  # (states, actions, episode's maze)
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
    """A plain-text report of point episodes ``(states[T+1, 4], actions[T, 2], episode's maze)``."""
    import numpy as np

    from ..point.robot import POINT

    lengths = np.array([len(a) for _, a, _ in collected])
    speed = np.concatenate([np.hypot(s[:, 2], s[:, 3]) for s, _, _ in collected])
    travelled = np.array([np.hypot(*np.diff(s[:, :2], axis=0).T).sum() for s, _, _ in collected])
    clear = np.array([POINT.clearance(m, s).min() for s, _, m in collected])
    force = np.concatenate([np.abs(a).ravel() for _, a, _ in collected])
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
    With ``--families`` the episodes are spread over generated maps (:func:`map_plan`), one
    generator run per map, numbered on through the dataset; every episode's metadata names its map.
    ``summarize(collected, maze, folder, dataset_id, report) -> (text(report), write_to(dir))``
    writes the statistics into the dataset's folder and returns how to print and copy them
    (``collected``: ``(states, actions, episode's maze)``; ``maze``: the ``--map``);
    ``description`` is formatted with ``episodes``, ``map`` and ``seed``."""
    from tqdm import tqdm

    from . import dataset as ds
    from .car_expert import GenerationReport

    config = expert_config(config, args.expert)
    spec = get_robot(robot)
    if args.max_steps > spec.max_episode_steps:
        raise CliError(f"--max-steps {args.max_steps} exceeds the env's time limit of "
                       f"{spec.max_episode_steps} steps")
    cell_size = spec.make_robot().cell_size
    generated = args.families is not None
    map_name = _map_name(args.map)
    dataset_id = args.dataset_id or (f"ditree/{robot}maze-generated-expert-v0" if generated
                                     else ds.default_dataset_id(robot, map_name))
    try:
        ds.validate_dataset_id(dataset_id)
    except ds.DatasetError as exc:
        raise CliError(str(exc)) from None
    final = ds.datasets_root() / dataset_id
    if final.exists() and not args.force:
        raise CliError(f"dataset {dataset_id!r} already exists at {final}; pass --force to overwrite it")
    maps = map_plan(args, robot, cell_size)
    maze = maps[0]["maze"] if maps[0]["spec"] is None else _load_map(args.map, cell_size)
    for m in maps:  # a map without start/goal pairs far enough apart fails here, before anything runs
        try:
            plan_episode(m["maze"], config, m["seed"], 0, args.max_steps)
        except MapError as exc:
            raise CliError(str(exc)) from None
    report = GenerationReport()
    bar = tqdm(total=args.episodes, unit="ep", disable=args.no_progress, dynamic_ncols=True,
               desc=f"{robot} expert")
    collected: list = []   # (states, actions, maze) for the statistics
    drops = {"n": 0}

    def progress(status: str) -> None:
        if status == "success":
            if bar.n < bar.total:
                bar.update(1)
        else:
            drops["n"] += 1
            bar.set_postfix(dropped=drops["n"], refresh=False)

    def batches():
        index = 0
        for m in maps:
            part = GenerationReport()
            extra_meta = ds.generated_map_metadata(m["spec"])
            for batch in generate(m["maze"], m["episodes"], m["seed"], config, max_steps=args.max_steps,
                                  batch_size=args.batch_size, report=part, progress=progress):
                collected.extend((ep.states, ep.actions, m["maze"]) for ep in batch)
                out = []
                for ep in batch:
                    out.append((buffer(ep, m["maze"], index), {**metadata(ep, m["name"]), **extra_meta}))
                    index += 1
                yield out
            _merge_report(report, part)

    t0 = time.perf_counter()
    held: dict = {}

    def extra() -> dict:
        held["report"] = {**report.as_dict(), "wall_time_s": time.perf_counter() - t0}
        meta = {"generator": generator, "robot": robot, "map_name": map_name,
                "seed": args.seed, "episodes": args.episodes, "max_steps": args.max_steps,
                "batch_size": args.batch_size, "config": asdict(config), "report": held["report"]}
        if generated:
            meta["generated_maps"] = generated_maps_metadata(args, maps)
        return meta

    def finalize(folder: Path) -> None:
        held["text"], held["write"] = summarize(collected, maze, folder, dataset_id, held["report"])

    env = ds.env_spec(spec.env_prefix, map_name)
    if generated:
        env = _procedural_env_spec(spec.env_prefix, args.families.split(","), maps) or env
    where = (f"{len(maps) - (maps[0]['spec'] is None)} generated maps ({args.families}, seeds "
             f"{args.map_seeds}) and {map_name}" if generated else map_name)
    try:
        path = ds.write_dataset(
            dataset_id, batches(), env, force=args.force, algorithm_name=algorithm_name,
            description=f"{args.episodes} " + description.format(map=where, seed=args.seed),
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


def generated_maps_metadata(args: argparse.Namespace, maps: list[dict]) -> dict:
    """The dataset metadata ``"ditree" -> "generated_maps"`` of a ``--families`` run."""
    return {"families": args.families.split(","), "map_seeds": list(_parse_seed_range(args.map_seeds)),
            "size": args.size, "map_share": args.map_share,
            "episodes_on_map": sum(m["episodes"] for m in maps if m["spec"] is None),
            "maps": [{"name": m["name"], "family": m["spec"].family, "seed": m["spec"].seed,
                      "index": m["spec"].index, "width": m["spec"].width, "height": m["spec"].height,
                      "episodes": m["episodes"]} for m in maps if m["spec"] is not None]}


def _merge_report(total, part) -> None:
    total.attempts += part.attempts
    total.kept += part.kept
    total.steps += part.steps
    total.dropped.update(part.dropped)
    total.dropped_by_start.update(part.dropped_by_start)


def _procedural_env_spec(prefix: str, families: list[str], maps: list[dict]):
    """``<prefix>-Procedural-v0`` over the run's families and map sides (its observation space
    covers every map of the dataset), or None if the robot has no procedural env."""
    import dataclasses

    import gymnasium as gym

    import ditree_envs  # noqa: F401  (registers the ids)

    try:
        env = gym.spec(f"{prefix}-Procedural-v0")
    except gym.error.Error:
        return None
    sides = [s for m in maps for s in m["maze"].shape]
    return dataclasses.replace(env, kwargs={**(env.kwargs or {}), "families": list(families),
                                            "sides": (min(sides), max(sides))})


def run_ant(args: argparse.Namespace) -> int:
    """``ditree-dataset ant``: the ant spec's expert hook (``--families`` spreads the episodes over
    generated maps, :func:`map_plan`, as for the car)."""
    from . import dataset as ds
    from .ant_expert import AntExpertConfig, generate_ant_dataset

    config = (expert_config(AntExpertConfig(), args.expert, flags={"action_noise": "--noise"})
              if args.expert else None)
    generated = args.families is not None
    maps = generated_meta = env = None
    dataset_id = args.dataset_id
    if generated:
        maps = map_plan(args, "ant", get_robot("ant").make_robot().cell_size)
        generated_meta = generated_maps_metadata(args, maps)
        env = _procedural_env_spec("AntMaze", args.families.split(","), maps)
        dataset_id = dataset_id or "ditree/antmaze-generated-expert-v0"
    try:
        path, text = generate_ant_dataset(
            args.episodes, seed=args.seed, dataset_id=dataset_id, force=args.force,
            noise=args.noise, map_name=args.map, max_steps=args.max_steps, batch_size=args.batch_size,
            stats_dir=args.stats_dir, progress=not args.no_progress, maps=maps,
            generated=generated_meta, env=env, config=config)
    except (ds.DatasetError, MapError, ValueError, RuntimeError) as exc:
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
    # ``python -m``: run the package's copy of this module, whose CliError the lazily imported
    # handlers raise (this copy, ``__main__``, has a CliError class of its own)
    from ditree_envs.experts.cli import main as package_main

    sys.exit(package_main())
