"""What the robots' envs share: the problem a constructor names, the reset option keys, drawing
the start and goal cells at reset, the checks a ``step`` makes (after a ``reset``, an action of the
right shape with no NaN) and the rule that ends a step (collision or goal)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium.error import ResetNeeded

from .maze import MapLike, Maze
from .scenarios import TRAIN_MAP, get_scenario

OPTION_KEYS = frozenset({"start_cell", "start_heading_deg", "goal_cell"})


def check_heading(value: Any) -> float | None:
    """A start heading in degrees, finite, taken modulo 360 (``math.fmod``: a heading within
    +-360 deg is unchanged, and one of 1e300 deg keeps the state inside the observation space)."""
    if value is None:
        return None
    try:
        deg = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"start_heading_deg must be a number of degrees, got {value!r}") from None
    if not math.isfinite(deg):
        raise ValueError(f"start_heading_deg must be finite, got {deg}")
    return math.fmod(deg, 360.0)


def check_steppable(reset_called: bool, done: bool) -> None:
    """Raise unless ``step`` may run: after a ``reset`` and before the episode has ended."""
    if not reset_called:
        raise ResetNeeded("step() called before reset(); call reset() first")
    if done:
        raise RuntimeError("step() called after the episode ended; call reset() first")


def resolve_problem(robot: str, cell_size: float, scenario: str | None, maze_map: MapLike | None,
                    start_cell, start_heading_deg: float | None,
                    goal_cell) -> tuple[Maze, str, dict[str, Any]]:
    """The maze, the scenario name and the reset defaults an env constructor was given.

    A built-in ``scenario`` sets the map, start, heading and goal (explicit arguments override
    its start, heading and goal); otherwise ``maze_map`` (default: the training maze) is loaded
    with no default cells. Cells are checked to be free on the map, the heading to be finite.
    """
    start_heading_deg = check_heading(start_heading_deg)
    if scenario is not None:
        if maze_map is not None:
            raise ValueError("give either scenario or maze_map, not both")
        sc = get_scenario(scenario, robot=robot)
        maze = sc.maze(cell_size)
        start_cell = sc.start_cell if start_cell is None else start_cell
        goal_cell = sc.goal_cell if goal_cell is None else goal_cell
        if start_heading_deg is None:
            start_heading_deg = sc.start_heading_deg
        name = sc.name
    else:
        maze = Maze.load(TRAIN_MAP if maze_map is None else maze_map, cell_size=cell_size)
        name = "custom"
    defaults = {
        "start_cell": None if start_cell is None else maze.check_free_cell(start_cell, "start"),
        "goal_cell": None if goal_cell is None else maze.check_free_cell(goal_cell, "goal"),
        "start_heading_deg": start_heading_deg,
    }
    return maze, name, defaults


def resolve_reset(maze: Maze, defaults: dict[str, Any], options: dict[str, Any] | None,
                  rng: np.random.Generator) -> tuple[tuple[int, int], tuple[int, int], float | None]:
    """The episode's start cell, goal cell and start heading (None = not given).

    ``options`` (``reset(options=...)``) override the env's ``defaults``; a cell given by neither is
    drawn uniformly from the free cells (the goal never equals the start). Unknown keys, cells
    outside the map, in a wall or not whole numbers, and a heading that is not finite raise
    errors that name them.
    """
    options = dict(options or {})
    unknown = set(options) - OPTION_KEYS
    if unknown:
        raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: {sorted(OPTION_KEYS)}")
    cfg = {**defaults, **{k: v for k, v in options.items() if v is not None}}
    free = maze.free_cells()
    start, goal = cfg.get("start_cell"), cfg.get("goal_cell")
    if start is None:
        start = tuple(free[rng.integers(len(free))])
    if goal is None:
        choices = [tuple(c) for c in free if tuple(c) != tuple(start)]
        goal = choices[rng.integers(len(choices))]
    return (maze.check_free_cell(start, "start"), maze.check_free_cell(goal, "goal"),
            check_heading(cfg.get("start_heading_deg")))


def check_action(action, action_dim: int) -> np.ndarray:
    """``action`` as a float64 vector of ``action_dim`` finite values; ValueError naming the problem."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (action_dim,):
        raise ValueError(f"action must have shape ({action_dim},), got {np.shape(action)}")
    if not np.isfinite(a).all():
        raise ValueError(f"action contains NaN or inf: {a}")
    return a


def step_outcome(robot, maze: Maze, state: np.ndarray, goal: np.ndarray,
                 collided: bool = False) -> tuple[bool, bool, float]:
    """``(success, collided, reward)`` of the state a step reached: a collision (the robot's own
    test, or ``collided`` already) ends the episode with -1, the goal disc (strictly inside
    ``robot.goal_tolerance``) with +1, anything else is 0."""
    collided = collided or bool(robot.in_collision(maze, state[None])[0])
    success = (not collided) and bool(np.hypot(*(state[:2] - goal)) < robot.goal_tolerance)
    return success, collided, 1.0 if success else (-1.0 if collided else 0.0)
