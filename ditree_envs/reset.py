"""What CarMaze and AntMaze share at reset: the option keys and drawing the start and goal cells."""

from __future__ import annotations

from typing import Any

import numpy as np

from .maze import Maze

OPTION_KEYS = frozenset({"start_cell", "start_heading_deg", "goal_cell"})


def resolve_reset(maze: Maze, defaults: dict[str, Any], options: dict[str, Any] | None,
                  rng: np.random.Generator) -> tuple[tuple[int, int], tuple[int, int], float | None]:
    """The episode's start cell, goal cell and start heading (None = not given).

    ``options`` (``reset(options=...)``) override the env's ``defaults``; a cell given by neither is
    drawn uniformly from the free cells (the goal never equals the start). Unknown keys and cells
    outside the map or in a wall raise errors that name them.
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
            cfg.get("start_heading_deg"))
