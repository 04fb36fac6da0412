"""The policy's inputs: normalisation statistics and the conditioning features (no torch).

One function, :func:`condition_features`, turns raw observations into network inputs. Training
(:mod:`planners.learning.train`) and planning (:class:`FlowPolicy`, hence the sampler) both call
it with the :class:`Normalization` stored in the checkpoint, so the two cannot drift apart (the
paper's code normalises v, D and delta at planning time only: FACTS §13.1 and §13.5).

Raw observation (all in physical units, batched):
    * ``local_map[B, N, N]``: 0 free / 1 wall, robot frame (rows = left axis, columns = forward);
    * ``robot_obs[B, k]``: the robot's features (:mod:`planners.learning.features`; the car's
      ``(v, D, delta)``, the ant's 29 posture and velocity values);
    * ``prev_action[B, m]``: the last executed action (zeros at the root);
    * ``rel_goal[B, 2]``: the target relative to the robot [m] (the car: in its frame
      ``(forward, left)``; the ant: world-aligned, like its map).

Network inputs:
    * the map rescaled to -1 (free) / +1 (wall);
    * ``(robot_obs - mean) / std`` and ``(prev_action - mean) / std`` with the dataset statistics
      (the previous action is normalised like any other action, zeros included);
    * goal features ``(u_1, u_2, tanh(r / s_1), tanh(r / s_2))``: the exact direction
      ``u = g / sqrt(r^2 + 0.01)`` at every range, and the distance ``r`` squashed at the scale
      of the local window and at maze scale (car 4 m and 16 m, ant 8 m and 32 m; stored in the
      normalisation), so a goal 10 m away still differs from one 20 m away (a per-component
      ``tanh`` would saturate both and blur the direction).

Actions are modelled in normalised space ``(a - mean) / std`` and mapped back with
``a * std + mean`` then clipped to the robot's action bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

GOAL_SCALES = (4.0, 16.0)  # the car's; checkpoints made before the ant store none
_STD_FLOOR = 1e-3


@dataclass
class Normalization:
    """Per-dimension statistics of the training data, stored in the checkpoint.

    Attributes:
        action_mean, action_std: ``[m]`` over all actions of the dataset.
        robot_obs_mean, robot_obs_std: ``[k]`` over the robot features of every sample.
        action_low, action_high: ``[m]`` the robot's action bounds (outputs are clipped to them).
        lateral_action: index of the action that mirrors (``u_delta``), or -1.
        lateral_obs: index of the robot observation that mirrors (``delta``), or -1.
        goal_scales: the distance scales [m] of the goal features.
    """

    action_mean: np.ndarray
    action_std: np.ndarray
    robot_obs_mean: np.ndarray
    robot_obs_std: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    lateral_action: int = 1
    lateral_obs: int = 2
    goal_scales: tuple[float, ...] = GOAL_SCALES

    def __post_init__(self) -> None:
        for name in ("action_mean", "action_std", "robot_obs_mean", "robot_obs_std", "action_low",
                     "action_high"):
            arr = np.asarray(getattr(self, name), dtype=np.float32).reshape(-1)
            if not np.isfinite(arr).all():
                raise ValueError(f"normalisation {name} is not finite: {arr}")
            setattr(self, name, arr)
        if (self.action_std <= 0).any() or (self.robot_obs_std <= 0).any():
            raise ValueError("normalisation standard deviations must be positive")
        self.goal_scales = tuple(float(x) for x in self.goal_scales)
        if not self.goal_scales or min(self.goal_scales) <= 0:
            raise ValueError(f"goal_scales must be positive, got {self.goal_scales}")

    @classmethod
    def from_data(cls, actions: np.ndarray, robot_obs: np.ndarray, action_low, action_high,
                  lateral_action: int = 1, lateral_obs: int = 2, mirrored: bool = True,
                  goal_scales: tuple[float, ...] = GOAL_SCALES) -> Normalization:
        """Statistics of ``actions[N, m]`` and ``robot_obs[N, k]``.

        With ``mirrored`` (the mirror augmentation is on) the mean of the lateral dimensions is
        set to 0: the augmented data are symmetric, whatever the raw data's bias.
        """
        a_mean, a_std = actions.mean(0), np.maximum(actions.std(0), _STD_FLOOR)
        o_mean, o_std = robot_obs.mean(0), np.maximum(robot_obs.std(0), _STD_FLOOR)
        if mirrored:
            if lateral_action >= 0:
                a_mean[lateral_action] = 0.0
                a_std[lateral_action] = max(np.sqrt(np.mean(actions[:, lateral_action] ** 2)), _STD_FLOOR)
            if lateral_obs >= 0:
                o_mean[lateral_obs] = 0.0
                o_std[lateral_obs] = max(np.sqrt(np.mean(robot_obs[:, lateral_obs] ** 2)), _STD_FLOOR)
        return cls(a_mean, a_std, o_mean, o_std, action_low, action_high, lateral_action, lateral_obs,
                   goal_scales)

    def to_dict(self) -> dict[str, Any]:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else list(v) if isinstance(v, tuple) else v)
                for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalization:
        """The statistics stored by :meth:`to_dict`; ValueError on anything else."""
        if not isinstance(d, dict):
            raise ValueError(f"normalisation must be a dict of statistics, got {type(d).__name__}")
        names = {f for f in cls.__dataclass_fields__}
        unknown, missing = sorted(set(d) - names), sorted(f for f in ("action_mean", "action_std",
                                  "robot_obs_mean", "robot_obs_std", "action_low", "action_high")
                                                          if f not in d)
        if unknown or missing:
            raise ValueError(f"normalisation has unknown entries {unknown} or lacks {missing}")
        try:
            return cls(**d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"unreadable normalisation: {e}") from e

    def normalize_actions(self, a: np.ndarray) -> np.ndarray:
        return ((a - self.action_mean) / self.action_std).astype(np.float32)

    def unnormalize_actions(self, a: np.ndarray) -> np.ndarray:
        return np.asarray(a, dtype=np.float64) * self.action_std + self.action_mean


def condition_features(norm: Normalization, local_map: np.ndarray, robot_obs: np.ndarray,
                       prev_action: np.ndarray, rel_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raw observations -> ``(map[B, N, N] in -1/+1, cond[B, COND_DIM])``, float32.

    The single place where observations become network inputs, for training and planning alike
    (see the module docstring for the choices).
    """
    m = np.asarray(local_map, dtype=np.float32) * 2.0 - 1.0
    o = (np.asarray(robot_obs, dtype=np.float32) - norm.robot_obs_mean) / norm.robot_obs_std
    p = (np.asarray(prev_action, dtype=np.float32) - norm.action_mean) / norm.action_std
    g = np.asarray(rel_goal, dtype=np.float32)
    r = np.sqrt((g * g).sum(-1, keepdims=True))
    u = g / np.sqrt(r * r + 0.01)
    goal = [u] + [np.tanh(r / s) for s in norm.goal_scales]
    cond = np.concatenate([o, p] + goal, axis=-1).astype(np.float32)
    return m, cond


def mirror(local_map: np.ndarray, robot_obs: np.ndarray, prev_action: np.ndarray, rel_goal: np.ndarray,
           actions: np.ndarray, norm: Normalization) -> tuple[np.ndarray, ...]:
    """Reflect raw samples about the robot's forward axis (FACTS §7 "mirror").

    Flips the map's lateral (row) axis and negates the goal's lateral component, ``delta`` and
    every ``u_delta`` (the previous action's and the chunk's). Returns new arrays.

    Raises:
        ValueError: the robot has no mirror symmetry (``lateral_action`` and ``lateral_obs`` -1).
    """
    if norm.lateral_action < 0 and norm.lateral_obs < 0:
        raise ValueError("this robot's features have no mirror symmetry; train with mirror_p = 0")
    local_map = local_map[..., ::-1, :].copy()
    robot_obs = robot_obs.copy()
    prev_action = prev_action.copy()
    rel_goal = rel_goal.copy()
    actions = actions.copy()
    rel_goal[..., 1] *= -1
    if norm.lateral_obs >= 0:
        robot_obs[..., norm.lateral_obs] *= -1
    if norm.lateral_action >= 0:
        prev_action[..., norm.lateral_action] *= -1
        actions[..., norm.lateral_action] *= -1
    return local_map, robot_obs, prev_action, rel_goal, actions
