"""The learned action sampler that turns a kinodynamic RRT into DiTree.

:class:`FlowSampler` implements the tree's action-sampler protocol: given K tree states and K
targets it returns K action chunks, batched in one network call. Per state it builds what the
policy was trained on -- the local map and the target relative to the robot (in the frame the
robot's policy uses), the robot features (:mod:`planners.learning.features`) and the previous
action -- and samples a chunk from noise drawn from the caller's numpy generator, so a seeded
planner is reproducible.
"""

from __future__ import annotations

import warnings
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ditree_envs.robots import find_robot, get_robot, robot_names

from ..checks import SHIPPED_POLICIES, policy_names
from ..samplers import Edges
from .checkpoint import CheckpointError
from .features import robot_features
from .policy import FlowPolicy


def shipped_robots() -> list[str]:
    """The registered robots whose spec names a checkpoint shipped in the package."""
    return [r for r in robot_names() if get_robot(r).checkpoint]




def _shipped(robot: str, file: str | None, what: str) -> Path:
    if not file:
        raise CheckpointError(f"no {what} ships for robot {robot!r} (shipped: {shipped_robots()})")
    path = Path(str(resources.files("planners") / "checkpoints" / file))
    if not path.is_file():
        raise CheckpointError(f"the shipped {what} {path} is missing; reinstall ditree or "
                              f"train one with `ditree-train {robot} --ship`")
    return path


def default_checkpoint(robot: str = "car", kind: str = "flow") -> Path:
    """A checkpoint shipped inside the package for ``robot`` (``planners/checkpoints/``, the
    files its registry entry names: :class:`ditree_envs.robots.RobotSpec`).

    ``kind`` "flow" is the flow-matching policy (``spec.checkpoint``), "student" its one-step
    student (``spec.student_checkpoint``), "auto" the student where one ships, else the flow;
    any other name one of the robot's ``spec.named_checkpoints`` (the car: ``flow-onemaze``,
    ``student-onemaze``).

    Raises:
        CheckpointError: no such checkpoint ships for this robot, or its file is missing.
        ValueError: ``kind`` names no shipped checkpoint of any robot.
    """
    if kind not in ("auto", *policy_names()):
        raise ValueError(f"unknown shipped checkpoint kind {kind!r}; choose from auto, "
                         f"{', '.join(policy_names())}")
    spec = find_robot(robot)
    if spec is None or not spec.checkpoint:
        raise CheckpointError(f"no trained policy ships for robot {robot!r} (available: {shipped_robots()})")
    if kind not in ("auto", *SHIPPED_POLICIES):
        if kind not in spec.named_checkpoints:
            have = ", ".join(("flow", "student") if spec.student_checkpoint else ("flow",))
            raise CheckpointError(f"no {kind!r} policy ships for robot {robot!r} (it ships: "
                                  f"{', '.join([have, *spec.named_checkpoints])})")
        return _shipped(robot, spec.named_checkpoints[kind], f"{kind} policy")
    if kind == "student" or (kind == "auto" and spec.student_checkpoint):
        return _shipped(robot, spec.student_checkpoint, "one-step student policy")
    return _shipped(robot, spec.checkpoint, "policy checkpoint")


def teacher_sha256(policy: FlowPolicy) -> str | None:
    """The SHA-256 of the flow checkpoint a distilled policy was fitted to (None: not distilled)."""
    training = policy.checkpoint.training if policy.checkpoint is not None else {}
    return (training.get("distillation") or {}).get("teacher_sha256")


def load_shipped(robot: str, **policy_kw: Any) -> FlowPolicy:
    """The robot's default policy: its shipped student while that is the student of the shipped
    flow checkpoint (the teacher's SHA-256 it records matches the file), else the flow, with a
    warning when a student ships but was distilled from other weights (retrained or re-shipped
    without ``python -m planners.learning.distill ROBOT --ship``)."""
    spec = find_robot(robot)
    flow = default_checkpoint(robot, "flow")
    if spec is not None and spec.student_checkpoint:
        student = FlowPolicy.from_checkpoint(default_checkpoint(robot, "student"), robot=robot, **policy_kw)
        if teacher_sha256(student) == _file_sha256(flow):
            return student
        key = f"stale-student:{flow}"
        if key not in _WARNED:
            _WARNED.add(key)
            warnings.warn(f"the shipped one-step student of the {robot} was distilled from other weights "
                          f"than {flow.name}; planning with the flow policy (distil it again with "
                          f"`python -m planners.learning.distill {robot} --ship`)", RuntimeWarning,
                          stacklevel=3)
    return FlowPolicy.from_checkpoint(flow, robot=robot, **policy_kw)


def resolve_checkpoint(robot: str, checkpoint: str | Path | None, **policy_kw: Any) -> FlowPolicy:
    """A planner's ``checkpoint`` setting -> the policy: None or "" the robot's default
    (:func:`load_shipped`), "flow" / "student" or a name of ``named_checkpoints`` (the car's
    "flow-onemaze" / "student-onemaze") that shipped file, else a path."""
    if not checkpoint:
        return load_shipped(robot, **policy_kw)
    if str(checkpoint) in policy_names():
        path = default_checkpoint(robot, str(checkpoint))
        return FlowPolicy.from_checkpoint(path, robot=robot, **policy_kw)
    return FlowPolicy.from_checkpoint(checkpoint, robot=robot, **policy_kw)


_WARNED: set[str] = set()


def _file_sha256(path: Path) -> str:
    from .graph import file_sha256

    return file_sha256(path)


class FlowSampler:
    """Action chunks from the flow-matching policy, one per (state, target) pair.

    Args:
        policy: a loaded :class:`FlowPolicy`, or None to load ``checkpoint``.
        checkpoint: a checkpoint path, "flow" or "student" (a shipped one); None means the
            robot's default (:func:`load_shipped`: its student where one ships).
        robot: the robot the policy must be trained for.
        goal_bias: probability that a row's policy target is the problem's goal instead of the
            tree's target, drawn per row ("diffusion goal bias"; the paper's 0.85 means the true
            goal conditions 87 % of the edges with the tree's 15 % goal targets).
        execute_steps: actions executed per policy call. With 8 (the paper's receding horizon)
            an edge of ``edge_steps`` is built closed-loop: 8 actions, propagate, re-plan from the
            new state, ...; with ``edge_steps`` it is one open-loop chunk (one network call).
        edge_steps: actions per returned edge (a multiple of ``execute_steps``, at most the
            policy horizon when open-loop).
        **policy_kw: passed to :meth:`FlowPolicy.from_checkpoint` (``euler_steps``, ``backend``,
            ``num_threads``); the default backend runs the checkpoint's exported graph without
            torch when it is current.
    """

    name = "flow"

    def __init__(self, policy: FlowPolicy | None = None, checkpoint: str | Path | None = None,
                 robot: str = "car", goal_bias: float = 0.85, execute_steps: int = 8,
                 edge_steps: int = 64, **policy_kw: Any):
        if policy is None:
            policy = resolve_checkpoint(robot, checkpoint, **policy_kw)
        elif policy.robot != robot:
            raise CheckpointError(f"the policy was trained for robot {policy.robot!r}, not {robot!r}")
        if not 0.0 <= goal_bias <= 1.0:
            raise ValueError(f"goal_bias must be in [0, 1], got {goal_bias}")
        if not 1 <= execute_steps <= policy.horizon or edge_steps % execute_steps:
            raise ValueError(f"execute_steps must be in [1, {policy.horizon}] and divide edge_steps "
                             f"({edge_steps}), got {execute_steps}")
        self.policy = policy
        self.robot = robot
        self.goal_bias = float(goal_bias)
        self.execute_steps = int(execute_steps)
        self.edge_steps = int(edge_steps)
        self._features = robot_features(robot)

    @property
    def horizon(self) -> int:
        """Actions per returned edge."""
        return self.edge_steps

    def observations(self, problem, states: np.ndarray, targets: np.ndarray,
                     prev_actions: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The policy's raw observation for each (state, target position) pair."""
        states = np.asarray(states, dtype=np.float64).reshape(-1, problem.state_dim)
        K = len(states)
        targets = np.broadcast_to(np.asarray(targets, dtype=np.float64), (K, 2))
        if prev_actions is None:
            prev_actions = np.zeros((K, problem.action_dim))
        prev_actions = np.broadcast_to(np.asarray(prev_actions, dtype=np.float64), (K, problem.action_dim))
        local_map, rel_goal = self._features.view(problem.robot, problem.maze, states, targets)
        return {"local_map": local_map, "robot_obs": self._features.robot_obs(states),
                "prev_action": prev_actions, "rel_goal": rel_goal}

    def sample(self, problem, states: np.ndarray, targets: np.ndarray, *,
               rng: np.random.Generator | None = None, context: Any = None,
               prev_actions: np.ndarray | None = None) -> np.ndarray:
        """``states[K, n], targets[K, 2 or n] -> actions[K, edge_steps, m]`` (physical, clipped).

        The tree's sampler protocol, plus ``prev_actions``: targets may be positions or full
        states; ``rng`` draws the noise and the goal-bias rows (a fresh generator if None); the
        previous action of each row is ``prev_actions`` when given, else the last action of each
        node's incoming edge in ``context``'s tree (zeros at the root, as in training), else zeros.
        """
        return self._draw(problem, states, targets, rng, context, prev_actions, simulate=False).actions

    def sample_edges(self, problem, states: np.ndarray, targets: np.ndarray, *,
                     rng: np.random.Generator | None = None, context: Any = None,
                     prev_actions: np.ndarray | None = None,
                     action_offset: np.ndarray | None = None) -> Edges:
        """As :meth:`sample` (the same actions for the same draws), with the trajectories: a
        closed-loop edge is simulated chunk by chunk to re-plan from each chunk's end, so its
        states come for the price of the last chunk (``Edges.states``, exactly
        ``problem.propagate(states, actions)``; the robots' rollouts do not depend on how a
        sequence is cut). An open-loop edge (one chunk) has none: the caller propagates it.

        ``action_offset`` (``[K, m]`` or ``[m]``, physical units) is added to every action the
        policy gives a row, clipped to the action bounds, before it is executed: the closed loop
        re-plans from where the offset actions took the robot (a policy that drives faster or
        turns harder than the expert it imitates, and corrects for it)."""
        return self._draw(problem, states, targets, rng, context, prev_actions, simulate=True,
                          action_offset=action_offset)

    def _draw(self, problem, states, targets, rng, context, prev_actions, simulate: bool,
              action_offset: np.ndarray | None = None) -> Edges:
        rng = rng if rng is not None else np.random.default_rng()
        states = np.asarray(states, dtype=np.float64).reshape(-1, problem.state_dim)
        K = len(states)
        if action_offset is not None:
            action_offset = np.broadcast_to(np.asarray(action_offset, dtype=np.float64),
                                            (K, problem.action_dim))
            if not np.isfinite(action_offset).all():
                raise ValueError("action_offset must be finite")
        targets = np.asarray(targets, dtype=np.float64)
        if targets.shape[-1] != 2:
            targets = problem.robot.position(targets)
        targets = np.array(np.broadcast_to(targets, (K, 2)))
        if self.goal_bias > 0:
            targets[rng.random(K) < self.goal_bias] = problem.goal
        guide = getattr(context, "guide", None)
        if guide is not None and guide.lookahead_m > 0:
            aim = np.flatnonzero((targets == problem.goal).all(axis=1))  # at each chunk, a subgoal
        else:
            aim = np.zeros(0, dtype=np.intp)
        if prev_actions is None and context is not None:
            prev_actions = context.tree.incoming_actions(context.nodes)
            if len(prev_actions) != K:
                raise ValueError(f"the context names {len(prev_actions)} nodes for {K} rows")
        if self.execute_steps >= self.edge_steps:
            if len(aim):
                targets[aim] = guide.subgoal(problem.robot.position(states[aim]))
            chunk = self.policy.predict_action(self.observations(problem, states, targets, prev_actions),
                                               rng=rng)[:, :self.edge_steps]
            return Edges(self._offset(problem, chunk, action_offset))
        out = np.empty((K, self.edge_steps, problem.action_dim))
        traj = np.empty((K, self.edge_steps + 1, problem.state_dim)) if simulate else None
        if simulate:
            traj[:, 0] = states
        s, prev = states, prev_actions
        for k in range(0, self.edge_steps, self.execute_steps):
            if len(aim):
                targets[aim] = guide.subgoal(problem.robot.position(s[aim]))
            chunk = self.policy.predict_action(self.observations(problem, s, targets, prev), rng=rng)
            a = self._offset(problem, chunk[:, :self.execute_steps], action_offset)
            out[:, k:k + self.execute_steps] = a
            if simulate or k + self.execute_steps < self.edge_steps:
                rolled = problem.propagate(s, a)
                s, prev = rolled[:, -1], a[:, -1]
                if simulate:
                    traj[:, k + 1:k + 1 + self.execute_steps] = rolled[:, 1:]
        return Edges(out, states=traj)

    @staticmethod
    def _offset(problem, actions: np.ndarray, offset: np.ndarray | None) -> np.ndarray:
        """``actions[K, T, m]`` plus each row's ``offset[K, m]``, clipped to the action bounds."""
        if offset is None:
            return actions
        return np.clip(actions + offset[:, None], problem.action_low, problem.action_high)

