"""The planning problem a planner sees: a robot on a maze with a start and a goal region.

A planner never touches the Gymnasium env; it gets a :class:`PlanningProblem`, the way an OMPL
planner gets only a SpaceInformation. Envs hand one out through
``env.unwrapped.planning_problem()``; a user can also build one by hand with
:func:`make_problem`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from .maze import Maze


def arc_length(points: np.ndarray) -> np.ndarray:
    """``points[T, d] -> [T]``: the length along the polyline from its first point to each one."""
    points = np.asarray(points, dtype=np.float64)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=-1))])


def check_batch(states: np.ndarray, actions: np.ndarray, state_dim: int, action_dim: int) -> None:
    """Raise ValueError naming the problem unless ``states[B, n]``, ``actions[B, T, m]`` fit and are finite.

    Every robot's ``propagate`` calls it, so wrong shapes and NaN actions fail the same way.
    """
    if states.ndim != 2 or states.shape[1] != state_dim:
        raise ValueError(f"states must have shape [B, {state_dim}], got {states.shape}")
    if actions.ndim != 3 or actions.shape[2] != action_dim:
        raise ValueError(f"actions must have shape [B, T, {action_dim}], got {actions.shape}")
    if actions.shape[0] != states.shape[0]:
        raise ValueError(f"batch sizes differ: {states.shape[0]} states, {actions.shape[0]} action rows")
    if not np.isfinite(actions).all():
        raise ValueError("actions contain NaN or inf")
    if not np.isfinite(states).all():
        raise ValueError("states contain NaN or inf")


@runtime_checkable
class Robot(Protocol):
    """What a robot model provides to environments and planners. All methods are batched."""

    name: str
    state_dim: int
    action_dim: int
    dt: float
    action_low: np.ndarray
    action_high: np.ndarray
    goal_tolerance: float
    local_map_size: int

    def propagate(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``states[B, n], actions[B, T, m] -> states[B, T+1, n]``."""

    def in_collision(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        """``states[..., n] -> bool[...]``."""

    def position(self, states: np.ndarray) -> np.ndarray:
        """``states[..., n] -> xy[..., 2]``."""

    def local_map(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        """``states[B, n] -> maps[B, N, N]`` (0 free, 1 wall)."""

    def start_state(self, xy, heading_deg: float = 0.0) -> np.ndarray:
        """The robot at rest at ``xy`` facing ``heading_deg``."""

    def sample_states(self, rng: np.random.Generator, xy: np.ndarray) -> np.ndarray:
        """Random full states at the given positions ``xy[B, 2]`` (for tree-search targets)."""

    def clearance(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        """Distance from the footprint to the nearest wall [m], ``states[..., n] -> [...]``."""

    # Optional: ``actuator_limits: dict[int, tuple[float, float]]``, the state coordinates that
    # are actuator positions with hard limits (the car's throttle D and steering angle delta).
    # A robot that has it can be planned with ``headroom`` (:meth:`PlanningProblem.with_headroom`).


def actuator_limits(robot) -> dict[int, tuple[float, float]]:
    """The robot's actuator states and their limits (``{}`` for a robot that declares none)."""
    return dict(getattr(robot, "actuator_limits", None) or {})


def check_headroom(robot, headroom: float) -> None:
    """ValueError unless ``headroom`` is in [0, 1) and, where it is above 0, the robot declares
    actuator states with limits for it to keep clear of."""
    if not (np.isfinite(headroom) and 0.0 <= headroom < 1.0):
        raise ValueError(f"headroom must be in [0, 1), got {headroom}")
    if headroom > 0 and not actuator_limits(robot):
        raise ValueError(f"headroom={headroom:g} needs actuator states with limits, and robot "
                         f"{robot.name!r} declares none (its 'actuator_limits'); plan it with headroom=0")


@dataclass
class PlanningProblem:
    """Start state, goal region and the robot's batched operations on one maze.

    Attributes:
        robot: the robot model (dynamics, footprint, observation).
        maze: the map, at the robot's cell size.
        start: the start state, ``[n]``.
        goal: the goal position ``(x, y)``; reached when within ``goal_tolerance`` metres.
        goal_tolerance: radius of the goal disc in metres.
        name: a label for results and plots (the scenario name).
        margin: clearance [m] every valid state keeps from the walls beyond the footprint
            (:meth:`is_valid`); 0, the default, allows touching. A planner's ``margin`` tunable
            plans on :meth:`with_margin`; validation and execution use the true footprint. A
            start that is less clear (a replan from a robot that drifted towards a wall) plans
            with half its own clearance instead (:attr:`effective_margin`): the plan may leave
            the band it starts in, and go no deeper into it.
        headroom: share of each actuator state's range (the robot's ``actuator_limits``: the
            car's throttle and steering angle) a valid state leaves unused at either end, so
            that a tracker on a robot that is not quite the model has authority left to correct
            with (:meth:`with_headroom`); 0, the default, allows the full range.
    """

    robot: Robot
    maze: Maze
    start: np.ndarray
    goal: np.ndarray
    goal_tolerance: float
    name: str = ""
    meta: dict = field(default_factory=dict)
    margin: float = 0.0
    headroom: float = 0.0

    def __post_init__(self) -> None:
        self.start = np.asarray(self.start, dtype=np.float64).copy()
        self.goal = np.asarray(self.goal, dtype=np.float64).copy()
        if self.start.shape != (self.robot.state_dim,):
            raise ValueError(f"start must have shape ({self.robot.state_dim},), got {self.start.shape}")
        if self.goal.shape != (2,):
            raise ValueError(f"goal must be an (x, y) pair, got shape {self.goal.shape}")
        if not np.isfinite(self.start).all() or not np.isfinite(self.goal).all():
            raise ValueError("start and goal must be finite")
        if self.goal_tolerance <= 0:
            raise ValueError(f"goal_tolerance must be positive, got {self.goal_tolerance}")
        if self.robot.in_collision(self.maze, self.start[None])[0]:
            raise ValueError(f"start state {np.round(self.start[:2], 3).tolist()} is in collision "
                             f"on map {self.maze.name!r}")
        if not (np.isfinite(self.margin) and 0.0 <= self.margin < self.maze.cell_size / 2):
            raise ValueError(f"margin must be in [0, cell_size/2 = {self.maze.cell_size / 2}) m, "
                             f"got {self.margin}")
        self.effective_margin = self.margin
        if self.margin > 0:
            start_clearance = float(self.robot.clearance(self.maze, self.start[None])[0])
            if start_clearance <= self.margin:
                self.effective_margin = 0.5 * start_clearance
        check_headroom(self.robot, self.headroom)

    def with_margin(self, margin: float) -> PlanningProblem:
        """This problem with every valid state ``margin`` metres clear of the walls (a copy;
        ``self`` if the margin is already that); half the start's clearance where the start is
        not that clear (:attr:`margin`)."""
        if float(margin) == self.margin:
            return self
        return dataclasses.replace(self, margin=float(margin), meta=dict(self.meta))

    def with_headroom(self, headroom: float) -> PlanningProblem:
        """This problem with every valid state inside the middle ``1 - headroom`` of each
        actuator state's range (a copy; ``self`` if the headroom is already that). The start may
        lie outside (a replan from a moving robot, whose tracker used the headroom): that range
        then reaches out to the start's value (:meth:`actuator_box`), so the plan may stay
        where the robot already is but go no further. ValueError for a robot without actuator
        states or a headroom outside [0, 1)."""
        if float(headroom) == self.headroom:
            return self
        return dataclasses.replace(self, headroom=float(headroom), meta=dict(self.meta))

    def actuator_box(self) -> list[tuple[int, float, float]]:
        """``(state index, low, high)`` of each actuator state under :attr:`headroom` (``[]``
        without headroom): the middle ``1 - headroom`` of its range, widened to include the
        start's value where the start lies outside it (otherwise no edge from that start could
        be valid: an actuator state moves back at a bounded rate)."""
        if self.headroom <= 0:
            return []
        out = []
        for i, (lo, hi) in actuator_limits(self.robot).items():
            mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * (1.0 - self.headroom)
            s = float(self.start[int(i)])
            out.append((int(i), min(mid - half, s), max(mid + half, s)))
        return out

    # --- properties planners read ---------------------------------------------------------
    @property
    def dt(self) -> float:
        return self.robot.dt

    def path_length(self, states: np.ndarray) -> float:
        """Sum of the planar step lengths of the robot's position along ``states[T+1, n]`` [m]."""
        xy = self.robot.position(np.asarray(states, dtype=np.float64))
        return float(np.linalg.norm(np.diff(xy, axis=0), axis=-1).sum()) if len(xy) > 1 else 0.0

    @property
    def state_dim(self) -> int:
        return self.robot.state_dim

    @property
    def action_dim(self) -> int:
        return self.robot.action_dim

    @property
    def action_low(self) -> np.ndarray:
        return self.robot.action_low

    @property
    def action_high(self) -> np.ndarray:
        return self.robot.action_high

    # --- batched operations ---------------------------------------------------------------
    def propagate(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``states[B, n], actions[B, T, m] -> states[B, T+1, n]`` with the robot's dynamics."""
        return self.robot.propagate(states, actions)

    def is_valid(self, states: np.ndarray) -> np.ndarray:
        """True where states (any leading shape) are collision-free, and more than
        :attr:`margin` metres clear of the walls where the margin is set, with each actuator
        state inside its range less the :attr:`headroom`."""
        ok = ~self.robot.in_collision(self.maze, states)
        if self.effective_margin > 0:
            ok &= self.robot.clearance(self.maze, states) > self.effective_margin
        for i, lo, hi in self.actuator_box():
            ok &= (states[..., i] >= lo) & (states[..., i] <= hi)
        return ok

    def goal_distance(self, states: np.ndarray) -> np.ndarray:
        return np.linalg.norm(self.robot.position(states) - self.goal, axis=-1)

    def goal_reached(self, states: np.ndarray) -> np.ndarray:
        """True where the robot's position lies strictly inside the goal disc."""
        return self.goal_distance(states) < self.goal_tolerance

    def sample_positions(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` positions uniform over the whole map rectangle (walls included), ``[n, 2]``."""
        xmin, xmax, ymin, ymax = self.maze.bounds
        return np.column_stack([rng.uniform(xmin, xmax, n), rng.uniform(ymin, ymax, n)])

    def sample_states(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` random states with positions uniform over the map rectangle, ``[n, state_dim]``."""
        return self.robot.sample_states(rng, self.sample_positions(rng, n))

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Planar distance between the positions of states ``a`` and ``b`` (broadcasting)."""
        return np.linalg.norm(self.robot.position(a) - self.robot.position(b), axis=-1)

    def local_map(self, states: np.ndarray) -> np.ndarray:
        """Local occupancy crops ``[B, N, N]`` around states ``[B, n]``."""
        return self.robot.local_map(self.maze, np.asarray(states).reshape(-1, self.state_dim))

    def clearance(self, states: np.ndarray) -> np.ndarray:
        return self.robot.clearance(self.maze, states)
