"""CarMaze: the single-track car in a maze, as a Gymnasium environment.

The env is a thin stateful wrapper around the stateless dynamics and collision test that the
planners use too, so a trajectory found by a planner replays identically in the env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..maze import MapError, MapLike
from ..problem import PlanningProblem
from ..render import GOAL, ROBOT, TopDown
from ..reset import check_action, check_steppable, resolve_problem, resolve_reset, step_outcome
from . import dynamics
from .robot import CAR, DISC_OFFSET, DISC_RADIUS


class CarMazeEnv(gym.Env):
    """The car of FACTS §2 on a grid maze of 1 m cells.

    Args:
        scenario: a built-in scenario name (``"Warehouse1"``); sets map, start and goal.
        maze_map: a CSV path, a built-in map name or a list of lists (1 = wall, 0 = free).
        start_cell, start_heading_deg, goal_cell: the default problem; ``None`` cells are drawn
            uniformly from the free cells at each reset (and the heading from 0-360 deg).
        render_mode: ``None`` or ``"rgb_array"`` (top-down view).

    Observation: ``{"state": [6], "goal": [2] goal in the car frame (forward, left),
    "local_map": [20, 20] 0/1 crop in the car frame}``. Reward: +1 on reaching the goal (within
    0.5 m), -1 on collision, 0 otherwise; both end the episode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, scenario: str | None = None, maze_map: MapLike | None = None,
                 start_cell=None, start_heading_deg: float | None = None, goal_cell=None,
                 render_mode: str | None = None):
        maze, self.scenario_name, self._defaults = resolve_problem(
            "car", CAR.cell_size, scenario, maze_map, start_cell, start_heading_deg, goal_cell)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unsupported render_mode {render_mode!r}; use None or 'rgb_array'")
        self.maze = maze
        self.render_mode = render_mode
        n = CAR.local_map_size
        xmin, xmax, ymin, ymax = maze.bounds
        diag = float(np.hypot(xmax - xmin, ymax - ymin))
        # psi is integrated unwrapped; 1e4 rad is more than a time-limited episode can turn
        lo = np.array([xmin - 1, ymin - 1, -1e4, dynamics.V_LIMITS[0], dynamics.D_LIMITS[0],
                       dynamics.DELTA_LIMITS[0]])
        hi = np.array([xmax + 1, ymax + 1, 1e4, dynamics.V_LIMITS[1], dynamics.D_LIMITS[1],
                       dynamics.DELTA_LIMITS[1]])
        self.observation_space = spaces.Dict({
            "state": spaces.Box(lo, hi, (dynamics.STATE_DIM,), np.float64),
            "goal": spaces.Box(-diag, diag, (2,), np.float64),
            "local_map": spaces.Box(0.0, 1.0, (n, n), np.float32),
        })
        self.action_space = spaces.Box(CAR.action_low.astype(np.float32),
                                       CAR.action_high.astype(np.float32), dtype=np.float32)
        self._state = np.zeros(dynamics.STATE_DIM)
        self._goal = np.zeros(2)
        self._start = np.zeros(dynamics.STATE_DIM)
        self._done = False
        self._reset_called = False
        self._drawer: TopDown | None = None

    # --- Gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        start, goal, heading = resolve_reset(self.maze, self._defaults, options, self.np_random)
        if heading is None:
            heading = float(self.np_random.uniform(0.0, 360.0))
        self._start = CAR.start_state(self.maze.cell_to_world(start), float(heading))
        self._state = self._start.copy()
        self._goal = self.maze.cell_to_world(goal)
        self._start_cell, self._goal_cell, self._heading = start, goal, float(heading)
        self._done = False
        self._reset_called = True
        if CAR.in_collision(self.maze, self._state[None])[0]:
            raise MapError(f"start cell {start} puts the car in collision")
        return self._obs(), self._info()

    def step(self, action):
        a = check_action(action, dynamics.ACTION_DIM)
        check_steppable(self._reset_called, self._done)
        self._state = dynamics.propagate(self._state[None], a[None, None])[0, 1]
        success, collided, reward = step_outcome(CAR, self.maze, self._state, self._goal)
        self._done = collided or success
        return self._obs(), reward, self._done, False, self._info(success, collided)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._drawer is None:
            self._drawer = TopDown(self.maze, px_per_m=40)
        d = self._drawer
        img = d.canvas()
        d.disc(img, self._goal, CAR.goal_tolerance, GOAL, alpha=0.6)
        d.box(img, self._state[:2], self._state[2], 2 * (DISC_OFFSET + DISC_RADIUS), 2 * DISC_RADIUS, ROBOT)
        return img

    # --- hooks for planners, tests and users ----------------------------------------------
    def get_state(self) -> np.ndarray:
        """A copy of the full simulator state (the 6-D car state)."""
        return self._state.copy()

    def set_state(self, state) -> None:
        """Restore a state from :meth:`get_state` (or any valid 6-D car state)."""
        s = np.asarray(state, dtype=np.float64)
        if s.shape != (dynamics.STATE_DIM,) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite array of shape ({dynamics.STATE_DIM},), got {s.shape}")
        self._state = s.copy()
        self._done = False

    def planning_problem(self) -> PlanningProblem:
        """The current episode's start and goal as a :class:`PlanningProblem`."""
        return PlanningProblem(CAR, self.maze, self._start, self._goal, CAR.goal_tolerance,
                               name=self.scenario_name,
                               meta={"start_cell": self._start_cell, "goal_cell": self._goal_cell,
                                     "start_heading_deg": self._heading})

    # --- helpers --------------------------------------------------------------------------
    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "state": self._state.copy(),
            "goal": CAR.relative_goal(self._state, self._goal),
            "local_map": CAR.local_map(self.maze, self._state[None])[0],
        }

    def _info(self, success: bool = False, collided: bool = False) -> dict[str, Any]:
        return {"success": success, "collision": collided,
                "distance_to_goal": float(np.hypot(*(self._state[:2] - self._goal)))}


class ProceduralCarMazeEnv(CarMazeEnv):
    """CarMaze on a new generated map at every reset (:mod:`ditree_envs.procedural`).

    ``reset(seed=s)`` draws the same map and scenario for the same ``s``; ``reset()`` without a
    seed draws the next one from the env's generator. ``reset(options=...)`` takes ``family``,
    ``size`` (``(width, height)`` or ``"WxH"``), ``density`` and ``min_distance``.

    Args:
        families, sides, density, min_distance: see :class:`~ditree_envs.procedural.ProceduralProblems`
            (``families=None``: all of them).
        render_mode: as for :class:`CarMazeEnv`.
    """

    def __init__(self, families=None, sides=(12, 31), density: float | None = None,
                 min_distance: int | None = None, render_mode: str | None = None):
        # imported here: the fixed-map envs' import (part of the cold clock) stays without scipy.ndimage
        from ..procedural import ProceduralProblems

        self.problems = ProceduralProblems("car", families, sides, density, min_distance)
        super().__init__(maze_map=self.problems.bounding_maze().grid, render_mode=render_mode)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        gym.Env.reset(self, seed=seed)
        self.maze, row = self.problems.draw(self.np_random, options)
        self.scenario_name = row.scenario_name
        self._drawer = None
        return super().reset(options={"start_cell": row.start_cell, "goal_cell": row.goal_cell,
                                      "start_heading_deg": row.start_deg})
