"""Training samples for the flow policy, built in memory from a Minari dataset.

Each episode holds the robot's states ``state[T+1, n]``, the goal relative to the robot
``goal[T+1, 2]`` (the car's frame for the car, world-aligned for the ant), ``local_map[T+1, N, N]``
and ``actions[T, m]``. Two dataset layouts are read: the car's (observations ``state``, ``goal``,
``local_map``) and the goal-env layout of the ant (``observation``, ``achieved_goal``,
``desired_goal``, ``local_map``: the state is ``achieved_goal`` followed by ``observation``, or
``observation`` alone where it already holds the whole state, as gymnasium-robotics' PointMaze's does).
For a robot whose policy works in its yaw frame (the ant, :mod:`planners.learning.features`) the
map and the relative goal are recomputed from the states on the episode's map (its dataset's ditree
metadata's ``map_name``, or the generated map an episode of a ``--families`` dataset names),
exactly as the sampler computes them at planning time. Every step ``t = 0 .. T-1`` gives one
sample:

    * the local map, the robot features (:mod:`planners.learning.features`) and the relative
      goal at ``t``;
    * the previous action ``a[t-1]``, zeros (physical units) at ``t = 0`` -- exactly what the
      sampler passes at the root of the tree, and normalised like every other action;
    * the target chunk ``a[t : t+T_chunk]``. Windows that run past the end of the episode are
      padded by repeating the episode's last action, so the approach to the goal (the last
      ``T_chunk`` steps of every episode, which the paper's code drops) stays in the data; the
      first actions of such a window, the ones executed, are always real.

Episodes that end in a collision (a negative final reward) are left out (the ant's datasets
hold only the clean part of each episode already). The mirror augmentation
(:func:`planners.learning.policy.mirror`) is applied per batch with the given probability, for the
robots that have the symmetry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import RobotFeatures, robot_features
from .policy import Normalization, mirror


@dataclass
class Episode:
    """One expert episode in raw units (``T`` actions, ``T+1`` observations)."""

    state: np.ndarray
    goal: np.ndarray
    local_map: np.ndarray
    actions: np.ndarray


def _check_state_dim(state: np.ndarray, dataset_id: str, features: RobotFeatures) -> None:
    if state.shape[-1] != features.state_dim:
        raise ValueError(f"dataset {dataset_id!r} holds {state.shape[-1]}-D states, but the "
                         f"{features.robot} has {features.state_dim}: is it another robot's dataset?")


def _episode_arrays(obs: dict, dataset_id: str, features: RobotFeatures,
                    maze=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(state, relative goal, local_map)`` of one episode in either layout (module docstring)."""
    if "local_map" not in obs:
        raise KeyError(f"dataset {dataset_id!r}: observations lack 'local_map' (have {list(obs)})")
    if "state" in obs and "goal" in obs:
        state = np.asarray(obs["state"])
        _check_state_dim(state, dataset_id, features)
        return state, np.asarray(obs["goal"]), np.asarray(obs["local_map"])
    if all(k in obs for k in ("observation", "achieved_goal", "desired_goal")):
        state = np.asarray(obs["observation"])
        if state.shape[-1] != features.state_dim:  # the ant's: the position is not repeated
            state = np.concatenate([np.asarray(obs["achieved_goal"]), state], axis=-1)
        _check_state_dim(state, dataset_id, features)
        body = features.robot_object()
        goal = np.asarray(obs["desired_goal"])
        if features.yaw_frame:
            local_map, rel = features.view(body, maze, state, goal)
            return state, rel, local_map
        return state, body.relative_goal(state, goal), np.asarray(obs["local_map"])
    raise KeyError(f"dataset {dataset_id!r}: observations need 'state', 'goal', 'local_map' (car) or "
                   f"'observation', 'achieved_goal', 'desired_goal', 'local_map' (ant, point); "
                   f"have {list(obs)}")


def load_minari_episodes(dataset_id: str, robot: str = "car") -> list[Episode]:
    """Read every collision-free episode of a local Minari dataset (never downloads).

    Raises:
        FileNotFoundError: no such local dataset. KeyError: the observations lack a key.
        ValueError: no usable episode, or the states do not fit ``robot``.
    """
    import minari

    features = robot_features(robot)
    try:
        ds = minari.load_dataset(dataset_id)
    except Exception as e:
        raise FileNotFoundError(f"Minari dataset {dataset_id!r} could not be loaded ({e}); create it with "
                                f"`ditree-dataset {robot}` or set MINARI_DATASETS_PATH") from e
    mazes = _dataset_mazes(ds, dataset_id, features) if features.yaw_frame else None
    episodes = []
    for i, ep in enumerate(ds.iterate_episodes()):
        state, goal, local_map = _episode_arrays(ep.observations, dataset_id, features,
                                                 None if mazes is None else mazes[i])
        if len(ep.actions) == 0:
            continue
        if ep.rewards is not None and len(ep.rewards) and float(ep.rewards[-1]) < 0:
            continue
        episodes.append(Episode(state, goal, local_map, np.asarray(ep.actions)))
    if not episodes:
        raise ValueError(f"dataset {dataset_id!r} has no usable episodes")
    return episodes


def _dataset_mazes(ds, dataset_id: str, features: RobotFeatures) -> list:
    """The maze each episode of a dataset was recorded on, from its ditree metadata, at the robot's
    cell size (the dataset's map, or an episode's generated map, regenerated from its seed)."""
    from ditree_envs.experts.dataset import dataset_mazes

    meta = ds.storage.metadata.get("ditree") or {}
    if not meta.get("map_name"):
        raise KeyError(f"dataset {dataset_id!r} does not record its map (metadata 'ditree' -> 'map_name'), "
                       f"which the {features.robot}'s policy inputs are recomputed on")
    return dataset_mazes(ds, features.robot_object().cell_size)[1]


class ChunkDataset:
    """All samples of a list of episodes as flat numpy arrays; batches are gathered by index.

    Args:
        episodes: the episodes.
        horizon: actions per target chunk.
        features: the robot's features (default: the car's).
    """

    def __init__(self, episodes: list[Episode], horizon: int, features: RobotFeatures | None = None):
        if not episodes:
            raise ValueError("no episodes")
        self.horizon = int(horizon)
        self.features = features if features is not None else robot_features("car")
        maps, obs, goals, acts, prev, last = [], [], [], [], [], []
        offset = 0
        for ep in episodes:
            T = len(ep.actions)
            if ep.state.shape[0] < T or ep.goal.shape[0] < T or ep.local_map.shape[0] < T:
                raise ValueError(f"episode with {T} actions has too few observations")
            a = np.asarray(ep.actions, dtype=np.float32)
            maps.append(np.asarray(ep.local_map[:T] > 0.5, dtype=np.uint8))
            obs.append(np.asarray(self.features.robot_obs(ep.state[:T]), dtype=np.float32))
            goals.append(np.asarray(ep.goal[:T], dtype=np.float32))
            acts.append(a)
            prev.append(np.concatenate([np.zeros((1, a.shape[1]), np.float32), a[:-1]]))
            last.append(np.full(T, offset + T - 1, dtype=np.int64))
            offset += T
        self.local_map = np.concatenate(maps)
        self.robot_obs = np.concatenate(obs)
        self.rel_goal = np.concatenate(goals)
        self.actions = np.concatenate(acts)
        self.prev_action = np.concatenate(prev)
        self._last = np.concatenate(last)
        self.n_episodes = len(episodes)

    def __len__(self) -> int:
        return len(self.actions)

    def normalization(self, action_low, action_high, mirrored: bool = True) -> Normalization:
        """Dataset statistics (see :meth:`Normalization.from_data`), with the robot's symmetry
        indices and goal scales."""
        f = self.features
        return Normalization.from_data(self.actions, self.robot_obs, action_low, action_high,
                                       lateral_action=f.lateral_action, lateral_obs=f.lateral_obs,
                                       mirrored=mirrored and f.mirrorable, goal_scales=f.goal_scales)

    def batch(self, idx: np.ndarray, rng: np.random.Generator | None = None,
              mirror_p: float = 0.0, norm: Normalization | None = None) -> tuple[np.ndarray, ...]:
        """Raw samples ``(local_map, robot_obs, prev_action, rel_goal, chunk[B, T, m])`` at ``idx``.

        With ``mirror_p > 0`` (and ``rng``, ``norm``), each sample is mirrored with that
        probability.
        """
        idx = np.asarray(idx)
        win = np.minimum(idx[:, None] + np.arange(self.horizon)[None, :], self._last[idx][:, None])
        out = (self.local_map[idx].astype(np.float32), self.robot_obs[idx], self.prev_action[idx],
               self.rel_goal[idx], self.actions[win])
        if mirror_p > 0:
            if rng is None or norm is None:
                raise ValueError("mirroring needs rng and norm")
            flip = rng.random(len(idx)) < mirror_p
            if flip.any():
                flipped = mirror(*(x[flip] for x in out), norm=norm)
                for x, f in zip(out, flipped):  # every array of ``out`` is a fresh copy
                    x[flip] = f
        return out


def split_episodes(episodes: list[Episode], val_fraction: float, seed: int) -> tuple[list, list]:
    """Shuffle episodes with ``seed`` and hold out ``val_fraction`` of them (at least one) for a
    validation loss; with a single episode both lists hold it."""
    if len(episodes) < 2 or val_fraction <= 0:
        return episodes, episodes
    order = np.random.default_rng(seed).permutation(len(episodes))
    n_val = max(1, int(round(val_fraction * len(episodes))))
    return [episodes[i] for i in order[n_val:]], [episodes[i] for i in order[:n_val]]
