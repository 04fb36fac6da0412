"""What each robot's policy sees besides the map: its observation features, goal scales, symmetry.

One :class:`RobotFeatures` per robot is the single description that training
(:mod:`planners.learning.data`, :mod:`planners.learning.train`) and planning
(:class:`planners.learning.sampler.FlowSampler`) share, so the two build the same inputs. Its
values, and the function that computes the observation, are robot knowledge: they come from the
robot's entry in the robot registry (:attr:`ditree_envs.robots.RobotSpec.features`, defined in
``ditree_envs/car/spec.py`` and ``ditree_envs/ant/spec.py``). What the built-in robots' are, and why:

* **car**: ``(v, D, delta)``, the 3 dynamic states (position and heading are left out, as in the
  paper; the map and the goal are in the car's frame). Mirror symmetry about the forward axis
  (``u_delta`` and ``delta`` flip sign). Goal distance scales 4 m (the 4 m map window) and 16 m.
* **ant**: everything in the torso's yaw frame, so the policy is invariant to the ant's yaw:
  the 16 x 16 map turned with the yaw and the goal as ``(forward, left)`` of the torso
  (the ant robot's ``local_map`` with ``yaw_frame``), and 29 values per
  state: torso height, the torso orientation relative to its yaw as "rot6d" (the first two
  columns of ``Rz(-yaw) R``, read from MuJoCo's (w, x, y, z) quaternion; the paper's code reads
  it as (x, y, z, w), FACTS §6), the 8 hinge angles, the torso's linear velocity turned into the
  yaw frame, and the 11 other velocities (MuJoCo's free-joint angular velocity is already in the
  body frame). The paper conditions on a world-aligned map, a world-frame goal and the raw
  orientation; trained that way on our expert data, the policy walked in the same world
  direction whatever the goal (measured: docs/learning.md), because turning a world direction
  into leg torques through the yaw had to be learned from the data. No mirror augmentation
  (the paper's code has no ant branch either). Goal distance scales 8 m (half the 16 m map
  window) and 32 m (maze scale).

A robot's policy defaults (chunk length, map size) are part of its features too, so
``ditree-train ant`` builds the ant's network without further flags.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ditree_envs.robots import get_robot, resolve


@dataclass(frozen=True)
class RobotFeatures:
    """A robot's conditioning features and policy defaults.

    Attributes:
        robot: the robot's name ("car", "ant").
        state_dim: length of the robot's state.
        obs_dim: length of :meth:`robot_obs`' output.
        goal_scales: the distance scales [m] of the goal features ``tanh(r / s)``.
        lateral_action / lateral_obs: the action / observation index that changes sign under the
            mirror augmentation, or -1 where the robot has no mirror symmetry in its features.
        model: :class:`~planners.learning.model.ModelConfig` fields for this robot's network
            (``cond_dim`` is derived).
        execute_steps: actions executed per policy call in training's validation rollouts.
        val_max_steps: steps per validation rollout.
        mirror_p: the training default for the mirror augmentation.
        yaw_frame: the map and the goal are taken in the robot's yaw frame (robots whose own
            ``local_map`` / ``relative_goal`` are world-aligned by default, the ant).
    """

    robot: str
    state_dim: int
    obs_dim: int
    goal_scales: tuple[float, ...]
    lateral_action: int
    lateral_obs: int
    _obs: Callable[[np.ndarray], np.ndarray] = field(repr=False, compare=False)
    model: dict[str, Any] = field(default_factory=dict, compare=False)
    execute_steps: int = 8
    val_max_steps: int = 1000
    mirror_p: float = 0.5
    yaw_frame: bool = False

    @property
    def mirrorable(self) -> bool:
        return self.lateral_action >= 0 or self.lateral_obs >= 0

    def cond_width(self, action_dim: int, n_goal_scales: int) -> int:
        """Length of the network's robot feature vector for this robot's observation, an action
        of ``action_dim`` and a goal with ``n_goal_scales`` distance features (+ 2 direction)."""
        return self.obs_dim + action_dim + 2 + n_goal_scales

    @property
    def cond_dim(self) -> int:
        """:meth:`cond_width` of this robot's default network and goal scales."""
        return self.cond_width(self.model.get("action_dim", 2), len(self.goal_scales))

    def robot_obs(self, states: np.ndarray) -> np.ndarray:
        """``states[..., state_dim] -> [..., obs_dim]`` (float64, physical units)."""
        s = np.asarray(states, dtype=np.float64)
        if s.ndim == 0 or s.shape[-1] != self.state_dim:
            raise ValueError(f"{self.robot} states must have shape [..., {self.state_dim}], got {s.shape}")
        return self._obs(s)

    def view(self, robot, maze, states: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the policy sees around each state: ``(local_map[B, N, N], rel_goal[B, 2])`` of
        ``targets[B, 2]`` (positions), in the frame this robot's policy is trained in."""
        kw = {"yaw_frame": True} if self.yaw_frame else {}
        s = np.asarray(states, dtype=np.float64).reshape(-1, self.state_dim)
        return robot.local_map(maze, s, **kw), robot.relative_goal(s, targets, **kw)

    def model_config(self, **overrides: Any):
        """This robot's default :class:`ModelConfig`, with ``overrides``."""
        from .model import ModelConfig

        return ModelConfig(**{**self.model, "cond_dim": self.cond_dim, **overrides})

    def robot_object(self):
        """The robot model, from the robot registry (imported on first use: the ant's MuJoCo)."""
        return get_robot(self.robot).make_robot()


def _features(robot: str) -> RobotFeatures:
    spec = get_robot(robot)
    if not spec.features:
        raise ValueError(f"robot {robot!r} declares no policy features (RobotSpec.features)")
    f = dict(spec.features)
    return RobotFeatures(robot, _obs=resolve(f.pop("obs")), **f)


def robot_features(robot: str) -> RobotFeatures:
    """The :class:`RobotFeatures` of ``robot``, built from its registry entry
    (:attr:`ditree_envs.robots.RobotSpec.features`); ValueError naming the registered robots
    otherwise."""
    try:
        return _features(robot)
    except KeyError as exc:  # UnknownRobotError is also a ValueError; keep the message
        raise ValueError(str(exc)) from None
