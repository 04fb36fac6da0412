"""PointMaze: gymnasium-robotics' force-actuated ball in a maze, on the project's maps.

The env wraps gymnasium-robotics' ``PointMazeEnv`` (the class behind ``PointMaze_*-v3``) with the
maze's grid as its ``maze_map`` and changes only what the planning problems need: start and goal
are exact cell centres (gymnasium-robotics' +-0.25 m position noise is off), the observation
gains the robot's ``local_map``, and an episode ends on reaching the goal (0.45 m, gymnasium-
robotics' own radius) or on a collision of the ball's disc with the grid (reward -1), as in the
other robots' envs. Stepping runs gymnasium-robotics' own ``step`` (MuJoCo, with its velocity
clip); :class:`~ditree_envs.point.robot.PointRobot` integrates the same equations in closed form
for the planners, and a path planned with it replays here.
"""

from __future__ import annotations

import contextlib
import os
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from ..ant.robot import import_gymnasium_robotics
from ..maze import MapError, MapLike
from ..problem import PlanningProblem
from ..render import GOAL, ROBOT, TopDown
from ..reset import check_action, check_steppable, resolve_problem, resolve_reset, step_outcome
from .robot import ACTION_DIM, POINT, STATE_DIM

_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION


class PointMazeEnv(gym.Env):
    """The point mass of gymnasium-robotics' PointMaze on a grid maze of 1 m cells.

    Args:
        scenario: a built-in scenario name (``"Warehouse1"``); sets map, start and goal (the
            car's scenario tables: the same 1 m cells).
        maze_map: a CSV path, a built-in map name or a list of lists (1 = wall, 0 = free);
            the training maze when neither this nor ``scenario`` is given.
        start_cell, goal_cell: the default problem; ``None`` cells are drawn uniformly from the
            free cells at each reset. ``start_heading_deg`` is accepted and ignored (a ball has
            no heading), so the same scenario rows serve every robot.
        render_mode: ``None`` or ``"rgb_array"`` (a top-down numpy drawing; needs no OpenGL).

    Observation (gymnasium-robotics' layout): ``{"observation": [4] x, y, vx, vy;
    "achieved_goal": [2] x, y; "desired_goal": [2] goal x, y; "local_map": [20, 20] world-aligned
    0/1 crop at 0.25 m per sample}``. ``observation`` is the planner state. Reward: +1 on reaching
    the goal, -1 on collision, 0 otherwise; both end the episode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / POINT.dt))}

    def __init__(self, scenario: str | None = None, maze_map: MapLike | None = None,
                 start_cell=None, start_heading_deg: float | None = None, goal_cell=None,
                 render_mode: str | None = None):
        maze, self.scenario_name, self._defaults = resolve_problem(
            "point", POINT.cell_size, scenario, maze_map, start_cell, start_heading_deg, goal_cell)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unsupported render_mode {render_mode!r}; use None or 'rgb_array'")
        self.maze = maze
        self.render_mode = render_mode
        self._build_world()
        inner = self._inner.observation_space
        n = POINT.local_map_size
        self.observation_space = spaces.Dict({
            "observation": inner["observation"],
            "achieved_goal": inner["achieved_goal"],
            "desired_goal": inner["desired_goal"],
            "local_map": spaces.Box(0.0, 1.0, (n, n), np.float32),
        })
        if inner["observation"].shape != (STATE_DIM,):
            raise RuntimeError(f"gymnasium-robotics' point observation is {inner['observation'].shape}, "
                               f"expected ({STATE_DIM},)")
        self.action_space = self._inner.action_space
        self._goal = np.zeros(2)
        self._start = POINT.start_state((0.0, 0.0))
        self._start_cell = self._goal_cell = (0, 0)
        self._done = False
        self._reset_called = False
        self._drawer: TopDown | None = None

    def _build_world(self) -> None:
        """(Re)build gymnasium-robotics' maze world for ``self.maze``."""
        gr_point_maze = import_gymnasium_robotics("envs.maze.point_maze")
        self._inner = gr_point_maze.PointMazeEnv(maze_map=self.maze.grid.tolist(), continuing_task=False,
                                                 reset_target=False)
        self._inner.position_noise_range = 0.0  # exact start and goal (not a constructor kwarg)
        self._state_size = mujoco.mj_stateSize(self.model, _INTEGRATION)
        with contextlib.suppress(OSError):  # the model is loaded; gymnasium-robotics leaves the file
            os.remove(self._inner.tmp_xml_file_path)

    @property
    def model(self) -> mujoco.MjModel:
        """The maze world's MuJoCo model (gymnasium-robotics' own)."""
        return self._inner.point_env.model

    @property
    def data(self) -> mujoco.MjData:
        return self._inner.point_env.data

    # --- Gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        start, goal, _heading = resolve_reset(self.maze, self._defaults, options, self.np_random)
        self._inner.reset(seed=seed, options={"reset_cell": np.array(start), "goal_cell": np.array(goal)})
        self._start = POINT.start_state(self.maze.cell_to_world(start))
        self._goal = self.maze.cell_to_world(goal)
        if not np.array_equal(self._inner.goal, self._goal) or not np.array_equal(self.robot_state(),
                                                                                  self._start):
            raise RuntimeError(f"gymnasium-robotics placed the ball at {self.robot_state()[:2]} and the goal "
                               f"at {self._inner.goal}, not {self._start[:2]} and {self._goal}")
        self._start_cell, self._goal_cell = start, goal
        self._done = False
        self._reset_called = True
        if POINT.in_collision(self.maze, self._start[None])[0]:
            raise MapError(f"start cell {start} puts the ball in collision")
        return self._obs(), self._info()

    def step(self, action):
        a = check_action(action, ACTION_DIM)
        check_steppable(self._reset_called, self._done)
        self._inner.step(a)
        success, collided, reward = step_outcome(POINT, self.maze, self.robot_state(), self._goal)
        self._done = collided or success
        return self._obs(), reward, self._done, False, self._info(success, collided)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._drawer is None:
            self._drawer = TopDown(self.maze, px_per_m=40)
        d = self._drawer
        img = d.canvas()
        d.disc(img, self._goal, POINT.goal_tolerance, GOAL, alpha=0.6)
        d.disc(img, self.robot_state()[:2], POINT.radius, ROBOT)
        return img

    def close(self):
        self._inner.close()
        super().close()

    # --- hooks for planners, tests and users ----------------------------------------------
    def robot_state(self) -> np.ndarray:
        """The 4-D planner state ``[qpos, qvel]`` of the simulator now."""
        return np.concatenate([self.data.qpos, self.data.qvel])

    def get_state(self) -> np.ndarray:
        """The full simulator state: MuJoCo's ``mjSTATE_INTEGRATION`` vector; restoring it with
        :meth:`set_state` replays bit for bit."""
        st = np.empty(self._state_size)
        mujoco.mj_getState(self.model, self.data, st, _INTEGRATION)
        return st

    def set_state(self, state) -> None:
        """Restore a state from :meth:`get_state`, or start from a 4-D planner state."""
        s = np.asarray(state, dtype=np.float64)
        if s.shape not in ((self._state_size,), (STATE_DIM,)) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite array of shape ({self._state_size},) from "
                             f"get_state() or a ({STATE_DIM},) planner state, got {s.shape}")
        if s.shape == (STATE_DIM,):
            mujoco.mj_resetData(self.model, self.data)
            self.data.qpos[:] = s[:2]
            self.data.qvel[:] = s[2:]
        else:
            mujoco.mj_setState(self.model, self.data, s, _INTEGRATION)
        mujoco.mj_forward(self.model, self.data)
        self._done = False

    def planning_problem(self) -> PlanningProblem:
        """The current episode's start and goal as a :class:`PlanningProblem`."""
        return PlanningProblem(POINT, self.maze, self._start, self._goal, POINT.goal_tolerance,
                               name=self.scenario_name,
                               meta={"start_cell": self._start_cell, "goal_cell": self._goal_cell})

    # --- helpers --------------------------------------------------------------------------
    def _obs(self) -> dict[str, np.ndarray]:
        state = self.robot_state()
        return {
            "observation": state,
            "achieved_goal": state[:2].copy(),
            "desired_goal": self._goal.copy(),
            "local_map": POINT.local_map(self.maze, state[None])[0],
        }

    def _info(self, success: bool = False, collided: bool = False) -> dict[str, Any]:
        return {"success": success, "collision": collided,
                "distance_to_goal": float(np.hypot(*(self.robot_state()[:2] - self._goal)))}


class ProceduralPointMazeEnv(PointMazeEnv):
    """PointMaze on a new generated map at every reset (:mod:`ditree_envs.procedural`); the maze
    world is rebuilt for each map.

    ``reset(seed=s)`` draws the same map and scenario for the same ``s``; ``reset()`` without a
    seed draws the next one from the env's generator. ``reset(options=...)`` takes ``family``,
    ``size`` (``(width, height)`` or ``"WxH"``), ``density`` and ``min_distance``.
    """

    def __init__(self, families=None, sides=(12, 31), density: float | None = None,
                 min_distance: int | None = None, render_mode: str | None = None):
        from ..procedural import ProceduralProblems

        self.problems = ProceduralProblems("point", families, sides, density, min_distance)
        super().__init__(maze_map=self.problems.bounding_maze().grid, render_mode=render_mode)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        gym.Env.reset(self, seed=seed)
        self.maze, row = self.problems.draw(self.np_random, options)
        self.scenario_name = row.scenario_name
        self._drawer = None
        self._inner.close()
        self._build_world()
        return super().reset(options={"start_cell": row.start_cell, "goal_cell": row.goal_cell})
