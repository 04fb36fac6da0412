"""Expert episodes as Minari datasets, written atomically.

Each car episode becomes one Minari episode with the env's own ``Dict`` observation (``"state"``
[T+1, 6] - the raw simulator state -, ``"goal"`` [T+1, 2] in the car frame and ``"local_map"``
[T+1, 20, 20] float32 0/1, exactly what :class:`~ditree_envs.car.env.CarMazeEnv` returns), the
float32 rate actions [T, 2], the env's rewards / terminations / truncations and its infos
(``success``, ``collision``, ``distance_to_goal``; T+1 rows, reset info first). The reset
``options`` (start cell, goal cell, start heading) and ``seed`` make ``env.reset(seed=...,
options=...)`` restore the episode's start; the episode metadata adds the map, the grid path and
every drawn expert parameter; the dataset metadata key ``"ditree"`` holds the generator
configuration, seed and drop report.

Writing is all-or-nothing: the dataset is built under a hidden temporary root beside the real
one (same file system, ignored by Minari's listings), compressed, and moved into place with one
``os.replace``. An interruption leaves nothing behind at the dataset's id; the temporary root of a
writer that was killed is removed when the next one starts (:func:`remove_stale_temporaries`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import shutil
import uuid
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import gymnasium as gym
import numpy as np

from ..car.robot import CAR
from ..maze import Maze
from ..scenarios import TRAIN_MAP
from .car_expert import CarEpisode

DEFAULT_CAR_DATASET_ID = "ditree/carmaze-train-expert-v0"
DEFAULT_ANT_DATASET_ID = "ditree/antmaze-train-expert-v0"
_ID_RE = re.compile(r"^(?:[-\w]+/)*[-\w]+-v\d+$")
_TMP_PREFIX = ".ditree-tmp-"
_TRASH_PREFIX = ".ditree-trash-"


class DatasetError(ValueError):
    """A dataset id that cannot be used, or a dataset that cannot be written."""


class DatasetExistsError(DatasetError, FileExistsError):
    """A dataset with the id exists and ``force`` was not given."""


def validate_dataset_id(dataset_id: str) -> tuple[str | None, str, int]:
    """Check a Minari id ``(namespace/)name-vN`` before anything is created; returns its parts.

    Minari leaves a half-created folder behind for a bad id, so this runs first.
    """
    from minari.dataset.minari_dataset import parse_dataset_id

    if not isinstance(dataset_id, str) or not _ID_RE.fullmatch(dataset_id):
        raise DatasetError(f"invalid dataset id {dataset_id!r}: use (namespace/)name-vN with letters, "
                           f"digits, '-' and '_' only, e.g. {DEFAULT_CAR_DATASET_ID!r}")
    try:
        return parse_dataset_id(dataset_id)
    except (ValueError, TypeError) as exc:
        raise DatasetError(f"invalid dataset id {dataset_id!r}: {exc}") from None


def datasets_root() -> Path:
    """Minari's local root: ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets`` (created)."""
    root = os.environ.get("MINARI_DATASETS_PATH") or os.path.join(os.path.expanduser("~"), ".minari",
                                                                  "datasets")
    Path(root).mkdir(parents=True, exist_ok=True)
    return Path(root)


def dataset_dir(dataset_id: str) -> Path:
    """Where the dataset with this id lives (or would live)."""
    validate_dataset_id(dataset_id)
    return datasets_root() / dataset_id


def default_dataset_id(robot: str, map_name: str) -> str:
    """``ditree/<robot>maze-train-expert-v0`` on the training maze,
    ``ditree/<robot>maze-<map>-expert-v0`` on another map."""
    if map_name == TRAIN_MAP:
        return f"ditree/{robot}maze-train-expert-v0"
    slug = re.sub(r"[^\w-]+", "_", Path(map_name).stem).strip("_").lower() or "custom"
    return f"ditree/{robot}maze-{slug}-expert-v0"


def default_car_dataset_id(map_name: str) -> str:
    """The car's :func:`default_dataset_id` (:data:`DEFAULT_CAR_DATASET_ID` on the training maze)."""
    return default_dataset_id("car", map_name)


def env_spec(env_name: str, map_name: str) -> gym.envs.registration.EnvSpec:
    """The spec ``recover_environment()`` rebuilds: ``<env_name>-Train-v0`` on the training maze,
    ``<env_name>-v0`` on the map else (``env_name`` is ``CarMaze`` or ``AntMaze``)."""
    import ditree_envs  # noqa: F401  (registers the ids)

    if map_name == TRAIN_MAP:
        return gym.spec(f"{env_name}-Train-v0")
    return dataclasses.replace(gym.spec(f"{env_name}-v0"), kwargs={"maze_map": map_name})


def car_env_spec(map_name: str) -> gym.envs.registration.EnvSpec:
    """The car's :func:`env_spec`: ``CarMaze-Train-v0`` or ``CarMaze-v0`` on the map."""
    return env_spec("CarMaze", map_name)


# --- episodes --------------------------------------------------------------------------------
def episode_buffer(ep, observations: dict, options: dict, index: int):
    """The Minari :class:`EpisodeBuffer` of one successful expert episode (``ep.states``,
    ``ep.actions``, ``ep.goal``, ``ep.plan.seed``) with the env's ``observations``: reward +1 and
    termination at the last step, the env's infos, and the reset ``options``."""
    from minari.data_collector import EpisodeBuffer

    s = ep.states
    T = ep.steps
    dist = np.hypot(s[:, 0] - ep.goal[0], s[:, 1] - ep.goal[1])
    success = np.zeros(T + 1, dtype=bool)
    success[-1] = True
    rewards = np.zeros(T)
    rewards[-1] = 1.0
    terminations = np.zeros(T, dtype=bool)
    terminations[-1] = True
    infos = {"success": success, "collision": np.zeros(T + 1, dtype=bool), "distance_to_goal": dist}
    return EpisodeBuffer(id=index, seed=ep.plan.seed, options=options, observations=observations,
                         actions=ep.actions.astype(np.float32), rewards=rewards,
                         terminations=terminations, truncations=np.zeros(T, dtype=bool), infos=infos)


def car_episode_buffer(ep: CarEpisode, maze: Maze, index: int):
    """The Minari :class:`EpisodeBuffer` of one car episode (observations as CarMazeEnv gives them)."""
    s = ep.states
    obs = {"state": s.copy(), "goal": CAR.relative_goal(s, ep.goal),
           "local_map": CAR.local_map(maze, s).astype(np.float32)}
    options = {"start_cell": np.array(ep.plan.start_cell), "goal_cell": np.array(ep.plan.goal_cell),
               "start_heading_deg": float(ep.plan.heading_deg)}
    return episode_buffer(ep, obs, options, index)


def point_episode_buffer(ep, maze: Maze, index: int):
    """The Minari :class:`EpisodeBuffer` of one point episode (gymnasium-robotics' goal-env layout
    plus the local map, as :class:`~ditree_envs.point.env.PointMazeEnv` gives them)."""
    from ..point.robot import POINT

    s = ep.states
    obs = {"observation": s.copy(), "achieved_goal": s[:, :2].copy(),
           "desired_goal": np.repeat(np.asarray(ep.goal, dtype=np.float64)[None], len(s), axis=0),
           "local_map": POINT.local_map(maze, s).astype(np.float32)}
    options = {"start_cell": np.array(ep.plan.start_cell), "goal_cell": np.array(ep.plan.goal_cell)}
    return episode_buffer(ep, obs, options, index)


def point_episode_metadata(ep, map_name: str) -> dict:
    """Flat episode attributes of a point episode (``"expert/<name>"`` for the drawn parameters)."""
    meta = {"map_name": map_name, "attempt": int(ep.plan.attempt),
            "path_cells": np.asarray(ep.plan.path_cells), "min_clearance": float(ep.min_clearance),
            "goal_xy": np.asarray(ep.goal, dtype=np.float64)}
    meta.update({f"expert/{k}": float(v) for k, v in ep.plan.params.items()})
    return meta


def car_episode_metadata(ep: CarEpisode, map_name: str) -> dict:
    """Flat episode attributes (``"expert/<name>"`` for the drawn parameters); Minari unflattens '/'."""
    meta = {"map_name": map_name, "attempt": int(ep.plan.attempt),
            "aligned_start": bool(ep.plan.aligned_start), "path_cells": np.asarray(ep.plan.path_cells),
            "min_clearance": float(ep.min_clearance),
            "goal_xy": np.asarray(ep.goal, dtype=np.float64)}
    meta.update({f"expert/{k}": float(v) for k, v in ep.plan.params.items()})
    return meta


def generated_map_metadata(spec) -> dict:
    """The episode attributes that name an episode's generated map (``map_family``, ``map_seed``,
    ``map_index``; what :func:`dataset_mazes` regenerates it from), or ``{}`` for ``spec`` None
    (an episode on the dataset's own map)."""
    if spec is None:
        return {}
    return {"map_family": spec.family, "map_seed": int(spec.seed), "map_index": int(spec.index)}


def dataset_mazes(dataset, cell_size: float) -> tuple[Maze, list[Maze]]:
    """The map a Minari dataset was made on (its ditree metadata's ``map_name``, else the env
    spec's ``maze_map``) and the map of each episode, at ``cell_size``: that map, or for an
    episode on a generated map (a ``--families`` dataset) the map its ``generated_maps`` entry
    regenerates (:func:`ditree_envs.procedural.generate_map`).

    Raises:
        ValueError: the dataset does not name its map.
    """
    meta = dataset.storage.metadata.get("ditree") or {}
    map_name = meta.get("map_name")
    if map_name is None:
        spec = dataset.env_spec
        map_name = (spec.kwargs or {}).get("maze_map") if spec is not None else None
    if map_name is None:
        raise ValueError("the dataset does not say which map it was made on (metadata 'ditree' -> "
                         "'map_name')")
    maze = Maze.load(map_name, cell_size=cell_size)
    generated = meta.get("generated_maps")
    if not generated:
        return maze, [maze] * dataset.total_episodes
    from ..procedural import generate_map

    size = generated.get("size")
    mazes = {m["name"]: generate_map(m["family"], int(m["seed"]), int(m["index"]), size)[0].scaled(cell_size)
             for m in generated["maps"]}
    names = [e.get("map_name") for e in dataset.storage.get_episode_metadata(range(dataset.total_episodes))]
    return maze, [mazes.get(n, maze) for n in names]


# --- writing ---------------------------------------------------------------------------------
@contextlib.contextmanager
def _minari_root(path: Path) -> Iterator[None]:
    """Point Minari at another datasets root for the duration of the block (process-wide)."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(root: Path | None = None) -> list[tuple[Path, int]]:
    """Delete the hidden temporary folders of writers that were killed (their process no longer
    exists); returns each folder removed and its size in bytes."""
    root = datasets_root() if root is None else root
    removed = []
    for d in sorted(root.iterdir()):
        if d.is_dir() and d.name.startswith((_TMP_PREFIX, _TRASH_PREFIX)):
            try:
                pid = int(d.name.split("-")[2])
            except (IndexError, ValueError):
                continue
            if not _pid_alive(pid):
                size = sum(f.stat().st_size for f in d.rglob("*") if f.is_file() and not f.is_symlink())
                shutil.rmtree(d, ignore_errors=True)
                removed.append((d, size))
    return removed


def describe_removed(removed: list[tuple[Path, int]]) -> str:
    """One line about the stale temporaries removed (for the CLI and the warning)."""
    total = sum(size for _, size in removed) / 2**20
    names = ", ".join(str(d) for d, _ in removed)
    return (f"removed {len(removed)} temporary folder(s) left by a killed dataset writer "
            f"({total:.1f} MB): {names}")


def compress_hdf5(path: Path, level: int = 4, min_bytes: int = 1 << 16) -> None:
    """Rewrite an HDF5 file with gzip + shuffle on every numeric array of ``min_bytes`` or more.

    h5py (and so Minari) reads it transparently. The 0/1 float32 local maps shrink about 20x;
    smaller arrays are copied as they are. The file is replaced only when complete.
    """
    import h5py

    tmp = path.with_name(path.name + ".compressing")

    def copy(src, dst) -> None:
        dst.attrs.update(src.attrs)
        for key, obj in src.items():
            if isinstance(obj, h5py.Group):
                copy(obj, dst.create_group(key))
            elif obj.ndim >= 1 and obj.nbytes >= min_bytes and obj.dtype.kind in "fiub":
                chunks = (min(obj.shape[0], 256),) + obj.shape[1:]
                ds = dst.create_dataset(key, data=obj[()], maxshape=obj.maxshape, chunks=chunks,
                                        compression="gzip", compression_opts=level, shuffle=True)
                ds.attrs.update(obj.attrs)
            else:
                src.copy(obj, dst, name=key)

    try:
        with h5py.File(path, "r") as src, h5py.File(tmp, "w") as dst:
            copy(src, dst)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_dataset(dataset_id: str, batches: Iterable[list[tuple[object, dict]]],
                  env_spec: gym.envs.registration.EnvSpec, *, force: bool = False,
                  algorithm_name: str = "", description: str = "",
                  extra_metadata: Callable[[], dict] | None = None,
                  finalize: Callable[[Path], None] | None = None, compress: bool = True) -> Path:
    """Write episodes as a Minari dataset at ``dataset_id``, all at once or not at all.

    Args:
        dataset_id: ``(namespace/)name-vN``.
        batches: lists of ``(EpisodeBuffer, episode_metadata)``; consumed lazily, so a generator
            can simulate while earlier batches are on disk.
        env_spec: stored for ``recover_environment()``.
        force: replace an existing dataset with this id.
        algorithm_name, description: Minari metadata.
        extra_metadata: called after the last batch; its dict is stored under ``"ditree"``.
        finalize: called with the dataset's (temporary) folder before the move, e.g. to add files.
        compress: gzip the HDF5 arrays (default).

    Returns:
        The dataset's folder.

    Raises:
        DatasetError: a bad id, or no episodes.
        DatasetExistsError: the id exists and ``force`` is False.
    """
    import minari
    from minari.namespace import create_namespace, list_local_namespaces

    namespace = validate_dataset_id(dataset_id)[0]
    root = datasets_root()
    final = root / dataset_id
    if final.exists() and not force:
        raise DatasetExistsError(f"dataset {dataset_id!r} already exists at {final}; "
                                 f"pass --force (force=True) to overwrite it")
    removed = remove_stale_temporaries(root)
    if removed:
        warnings.warn(describe_removed(removed), stacklevel=2)
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp_root = root / f"{_TMP_PREFIX}{tag}"
    trash = root / f"{_TRASH_PREFIX}{tag}"
    try:
        with _minari_root(tmp_root):
            dataset = None
            metas: list[dict] = []
            for batch in batches:
                buffers = [b for b, _ in batch]
                metas += [m for _, m in batch]
                if dataset is None:
                    with warnings.catch_warnings():
                        warnings.filterwarnings("ignore", message=r".*is set to None", category=UserWarning)
                        dataset = minari.create_dataset_from_buffers(
                            dataset_id, buffers, env=env_spec, algorithm_name=algorithm_name,
                            author="ditree", description=description, data_format="hdf5")
                else:
                    dataset.storage.update_episodes(buffers)
            if dataset is None:
                raise DatasetError("no episodes to write")
            if compress:
                compress_hdf5(dataset.storage.data_path / "main_data.hdf5")
            # after compressing: the per-episode attributes are then written once
            dataset.storage.update_episode_metadata(metas, range(len(metas)))
            if extra_metadata is not None:
                dataset.storage.update_metadata({"ditree": extra_metadata()})
            if finalize is not None:
                finalize(tmp_root / dataset_id)
        if namespace is not None and namespace not in list_local_namespaces():
            create_namespace(namespace)
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists():
            os.replace(final, trash)
        os.replace(tmp_root / dataset_id, final)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
        shutil.rmtree(trash, ignore_errors=True)
    return final


def car_batches(episode_batches: Iterable[list[CarEpisode]], maze: Maze,
                map_name: str) -> Iterator[list[tuple[object, dict]]]:
    """Turn batches of car episodes into ``(EpisodeBuffer, metadata)`` batches, numbering from 0."""
    return episode_batches_to_buffers(episode_batches, maze, map_name, car_episode_buffer,
                                      car_episode_metadata)


def episode_batches_to_buffers(episode_batches: Iterable[list], maze: Maze, map_name: str,
                               buffer: Callable, metadata: Callable) -> Iterator[list[tuple[object, dict]]]:
    """Batches of episodes -> batches of ``(buffer(ep, maze, index), metadata(ep, map_name))``,
    numbering the episodes from 0."""
    index = 0
    for batch in episode_batches:
        out = []
        for ep in batch:
            out.append((buffer(ep, maze, index), metadata(ep, map_name)))
            index += 1
        yield out
