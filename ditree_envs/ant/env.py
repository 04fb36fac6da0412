"""AntMaze: MuJoCo's ant in a maze, built on gymnasium-robotics' AntMaze v5.

The env wraps gymnasium-robotics' ``AntMazeEnv`` (the class behind ``AntMaze_*-v5``) with the
maze's grid as its ``maze_map``, and changes only what the paper's problems need: the start and
the goal are exact cell centres (gymnasium-robotics' +-1 m position noise is off), the
observation has no contact forces (27-D ``observation``), and success, collision and reward follow
the planner's rules (goal within 1.8 m of the torso; the 1.2 m torso disc against the grid, or
the ant upside down). Stepping runs gymnasium-robotics' own ``step``; MuJoCo's state API gives
exact clone-state hooks.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from ..maze import MapError, MapLike
from ..problem import PlanningProblem
from ..render import GOAL, ROBOT, TopDown
from ..reset import check_action, check_steppable, resolve_problem, resolve_reset, step_outcome
from .robot import (
    ACTION_DIM,
    ANT,
    MAZE_HEIGHT,
    QPOS,
    QVEL,
    STATE_DIM,
    AntRobot,
    configure_model,
    import_gymnasium_robotics,
)

_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
TORSO_DRAW_RADIUS = 0.25  # m, the torso sphere of ant.xml
WALL_HEIGHT = MAZE_HEIGHT * ANT.cell_size  # m
DISC_COLOR = np.array([230, 150, 150], dtype=np.uint8)


def draw_ant(drawer: TopDown, img: np.ndarray, state: np.ndarray, color=ROBOT,
             disc_alpha: float = 0.35) -> None:
    """Draw the ant at ``state`` (29-D) on a :class:`TopDown` image: the collision disc (shaded),
    the torso and a tick along its heading. Needs no OpenGL."""
    s = np.asarray(state, dtype=np.float64)
    xy = s[:2]
    drawer.disc(img, xy, ANT.torso_radius, DISC_COLOR, alpha=disc_alpha)
    drawer.disc(img, xy, TORSO_DRAW_RADIUS, color)
    h = float(ANT.heading(s))
    tip = xy + 0.5 * ANT.torso_radius * np.array([np.cos(h), np.sin(h)])
    drawer.box(img, (xy + tip) / 2, h, 0.5 * ANT.torso_radius, 0.12, color)


class AntMazeEnv(gym.Env):
    """The ant of FACTS §3 on a grid maze of 4 m cells.

    Args:
        scenario: a built-in scenario name (``"Warehouse1"``); sets map, start and goal.
        maze_map: a CSV path, a built-in map name or a list of lists (1 = wall, 0 = free);
            the training maze when neither this nor ``scenario`` is given.
        start_cell, start_heading_deg, goal_cell: the default problem. ``None`` cells are drawn
            uniformly from the free cells at each reset; ``None`` heading means 0 (the paper's
            ant always starts with the identity quaternion).
        render_mode: ``None``, ``"rgb_array"`` (MuJoCo offscreen, a top-down camera over the
            whole maze; falls back to the drawing below with a warning where OpenGL is
            unavailable) or ``"top_down"`` (a numpy drawing of maze, torso disc and goal).
        width, height: rendered image size in pixels (``"rgb_array"``).

    Observation (gymnasium-robotics' layout, so D4RL/Minari AntMaze tools apply):
    ``{"observation": [27] z, quaternion, hinge angles, velocities; "achieved_goal": [2] torso
    x, y; "desired_goal": [2] goal x, y; "local_map": [16, 16] world-aligned 0/1 crop at 1 m per
    sample}``. ``achieved_goal + observation`` is the 29-D planner state (``qpos + qvel``).
    Reward: +1 on reaching the goal (torso within 1.8 m), -1 on collision (torso disc against
    the grid, or flipped), 0 otherwise; both end the episode. ``info["success"]`` uses the same
    1.8 m rule as :meth:`planning_problem` (not gymnasium-robotics' 0.45 m).
    """

    metadata = {"render_modes": ["rgb_array", "top_down"], "render_fps": int(round(1 / ANT.dt))}

    def __init__(self, scenario: str | None = None, maze_map: MapLike | None = None,
                 start_cell=None, start_heading_deg: float | None = None, goal_cell=None,
                 render_mode: str | None = None, width: int = 640, height: int = 480):
        maze, self.scenario_name, self._defaults = resolve_problem(
            "ant", ANT.cell_size, scenario, maze_map, start_cell, start_heading_deg, goal_cell)
        if render_mode not in (None, "rgb_array", "top_down"):
            raise ValueError(f"unsupported render_mode {render_mode!r}; use None, 'rgb_array' or 'top_down'")
        if int(width) <= 0 or int(height) <= 0:
            raise ValueError(f"width and height must be positive, got {width} x {height}")
        self.maze = maze
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self._build_world()
        inner_obs = self._inner.observation_space
        n = ANT.local_map_size
        self.observation_space = spaces.Dict({
            "observation": inner_obs["observation"],
            "achieved_goal": inner_obs["achieved_goal"],
            "desired_goal": inner_obs["desired_goal"],
            "local_map": spaces.Box(0.0, 1.0, (n, n), np.float32),
        })
        if inner_obs["observation"].shape != (STATE_DIM - 2,):
            raise RuntimeError(f"gymnasium-robotics' ant observation is {inner_obs['observation'].shape}, "
                               f"expected ({STATE_DIM - 2},)")
        self.action_space = self._inner.action_space
        self._state_size = mujoco.mj_stateSize(self.model, _INTEGRATION)
        self._goal = np.zeros(2)
        self._start = ANT.start_state((0.0, 0.0))
        self._start_cell = self._goal_cell = (0, 0)
        self._heading = 0.0
        self._done = False
        self._reset_called = False
        self._drawer: TopDown | None = None
        self._drawer_scale: float | None = None
        self._renderer = None
        self._camera = None
        self._gl_failed = False
        self._wall_robot: AntRobot | None = None

    def _build_world(self) -> None:
        """(Re)build gymnasium-robotics' maze world for ``self.maze``; a procedural env calls it
        again for each new map."""
        gr_ant_maze = import_gymnasium_robotics("envs.maze.ant_maze_v5")
        self._inner = gr_ant_maze.AntMazeEnv(
            maze_map=self.maze.grid.tolist(), continuing_task=False, reset_target=False,
            include_cfrc_ext_in_observation=False)
        self._inner.position_noise_range = 0.0  # exact start and goal (not a constructor kwarg)
        configure_model(self._inner.model)  # Markov in the 29-D state, as the planners' model
        with contextlib.suppress(OSError):  # the model is loaded; gymnasium-robotics leaves the file
            os.remove(self._inner.tmp_xml_file_path)

    # --- MuJoCo handles ---------------------------------------------------------------------
    @property
    def model(self) -> mujoco.MjModel:
        """The maze world's MuJoCo model (gymnasium-robotics' own)."""
        return self._inner.model

    @property
    def data(self) -> mujoco.MjData:
        return self._inner.data

    # --- Gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        start, goal, heading = resolve_reset(self.maze, self._defaults, options, self.np_random)
        heading = float(heading or 0.0)
        self._inner.reset(seed=seed, options={"reset_cell": np.array(start), "goal_cell": np.array(goal)})
        self._start = ANT.start_state(self.maze.cell_to_world(start), heading)
        self._goal = self.maze.cell_to_world(goal)
        if not np.array_equal(self._inner.goal, self._goal):
            raise RuntimeError(f"gymnasium-robotics placed the goal at {self._inner.goal}, not {self._goal}")
        self._write_state(self._start)
        self._start_cell, self._goal_cell, self._heading = start, goal, heading
        self._done = False
        self._reset_called = True
        if ANT.in_collision(self.maze, self._start[None])[0]:
            raise MapError(f"start cell {start} puts the ant in collision")
        return self._obs(), self._info()

    def step(self, action):
        a = check_action(action, ACTION_DIM)
        check_steppable(self._reset_called, self._done)
        t0 = self.data.time
        self._inner.step(a)
        state = self.robot_state()
        # MuJoCo resets a diverging simulation (time restarts at 0); propagate returns NaN there
        diverged = self.data.time < t0 + 0.5 * ANT.dt
        success, collided, reward = step_outcome(ANT, self.maze, state, self._goal, diverged)
        self._done = collided or success
        return self._obs(), reward, self._done, False, self._info(success, collided)

    def render(self):
        if self.render_mode is None:
            return None
        if self.render_mode == "rgb_array" and not self._gl_failed:
            try:
                return self._render_mujoco()
            except Exception as exc:  # no usable OpenGL backend
                self._gl_failed = True
                warnings.warn(f"MuJoCo offscreen rendering failed ({exc!r}); drawing the top-down "
                              f"view without OpenGL instead (set MUJOCO_GL=egl or osmesa)", stacklevel=2)
        return self.render_top_down()

    def render_top_down(self, px_per_m: float | None = None) -> np.ndarray:
        """A GL-free top-down image: walls, the goal disc (1.8 m), the torso disc and the torso."""
        if self._drawer is None or self._drawer_scale != px_per_m:
            self._drawer = TopDown(self.maze, px_per_m=px_per_m)
            self._drawer_scale = px_per_m
        d = self._drawer
        img = d.canvas()
        d.disc(img, self._goal, ANT.goal_tolerance, GOAL, alpha=0.6)
        draw_ant(d, img, self.robot_state())
        return img

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._inner.close()
        super().close()

    # --- hooks for planners, tests and users ----------------------------------------------
    def robot_state(self) -> np.ndarray:
        """The 29-D planner state ``[qpos, qvel]`` of the simulator now."""
        return np.concatenate([self.data.qpos, self.data.qvel])

    def get_state(self) -> np.ndarray:
        """The full simulator state: MuJoCo's ``mjSTATE_INTEGRATION`` vector (time, qpos, qvel,
        controls, solver warm-start, applied forces, ...); restoring it replays bit for bit."""
        st = np.empty(self._state_size)
        mujoco.mj_getState(self.model, self.data, st, _INTEGRATION)
        return st

    def set_state(self, state) -> None:
        """Restore a state from :meth:`get_state`, or start from a 29-D planner state.

        A 29-D state sets ``qpos``/``qvel`` on freshly reset data (time 0, zero warm-start), the
        same starting point :meth:`AntRobot.propagate` uses, so the two then step identically.
        """
        s = np.asarray(state, dtype=np.float64)
        if s.shape not in ((self._state_size,), (STATE_DIM,)) or not np.isfinite(s).all():
            raise ValueError(f"state must be a finite array of shape ({self._state_size},) from "
                             f"get_state() or a ({STATE_DIM},) planner state, got {s.shape}")
        if s.shape == (STATE_DIM,):
            self._write_state(s)
        else:
            mujoco.mj_setState(self.model, self.data, s, _INTEGRATION)
            mujoco.mj_forward(self.model, self.data)  # derived quantities for obs and rendering
        self._done = False

    def planning_problem(self, wall_contacts: bool = False) -> PlanningProblem:
        """The current episode's start and goal as a :class:`PlanningProblem`.

        Args:
            wall_contacts: propagate in this maze's MuJoCo world (walls simulated, identical to
                :meth:`step` in every case) instead of on the open floor (faster; identical on
                every collision-free prefix, see :mod:`ditree_envs.ant.robot`).
        """
        robot = ANT
        if wall_contacts:
            if self._wall_robot is None:
                self._wall_robot = AntRobot(self.maze)
            robot = self._wall_robot
        return PlanningProblem(robot, self.maze, self._start, self._goal, robot.goal_tolerance,
                               name=self.scenario_name,
                               meta={"start_cell": self._start_cell, "goal_cell": self._goal_cell,
                                     "start_heading_deg": self._heading})

    # --- helpers --------------------------------------------------------------------------
    def _write_state(self, s: np.ndarray) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = s[QPOS]
        self.data.qvel[:] = s[QVEL]
        mujoco.mj_forward(self.model, self.data)

    def _obs(self) -> dict[str, np.ndarray]:
        d = self.data
        return {
            "observation": np.concatenate([d.qpos[2:], d.qvel]),
            "achieved_goal": d.qpos[:2].copy(),
            "desired_goal": self._goal.copy(),
            "local_map": ANT.local_map(self.maze, self.robot_state()[None])[0],
        }

    def _info(self, success: bool = False, collided: bool = False) -> dict[str, Any]:
        state = self.robot_state()
        return {"success": success, "collision": collided,
                "flipped": bool(ANT.flipped(state)),
                "distance_to_goal": float(np.hypot(*(state[:2] - self._goal)))}

    def _render_mujoco(self) -> np.ndarray:
        m = self.model
        if self._renderer is None:
            m.vis.global_.offwidth = max(m.vis.global_.offwidth, self.width)
            m.vis.global_.offheight = max(m.vis.global_.offheight, self.height)
            self._renderer = mujoco.Renderer(m, height=self.height, width=self.width)
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = 0.0
            cam.elevation = -90.0
            cam.azimuth = 90.0  # image x = world x, image up = world y (row 0 at the top)
            xmin, xmax, ymin, ymax = self.maze.bounds
            half_h = max((ymax - ymin) / 2, (xmax - xmin) / 2 * self.height / self.width)
            fovy = np.radians(m.vis.global_.fovy)
            cam.distance = 1.05 * half_h / np.tan(fovy / 2) + WALL_HEIGHT  # walls' tops fit
            self._camera = cam
        self._renderer.update_scene(self.data, camera=self._camera)
        return self._renderer.render()



class ProceduralAntMazeEnv(AntMazeEnv):
    """AntMaze on a new generated map at every reset (:mod:`ditree_envs.procedural`); the
    maze world is rebuilt for each map (about 10 ms on a 31 x 31 map).

    ``reset(seed=s)`` draws the same map and scenario for the same ``s``; ``reset()`` without a
    seed draws the next one from the env's generator. ``reset(options=...)`` takes ``family``,
    ``size`` (``(width, height)`` or ``"WxH"``), ``density`` and ``min_distance``. The start
    heading is the scenario's (drawn uniformly), not the fixed 0 of the built-in ant scenarios.

    Args:
        families, sides, density, min_distance: see :class:`~ditree_envs.procedural.ProceduralProblems`
            (``families=None``: all of them).
        render_mode, width, height: as for :class:`AntMazeEnv`.
    """

    def __init__(self, families=None, sides=(12, 31), density: float | None = None,
                 min_distance: int | None = None, render_mode: str | None = None,
                 width: int = 640, height: int = 480):
        # imported here: the fixed-map envs' import (part of the cold clock) stays without scipy.ndimage
        from ..procedural import ProceduralProblems

        self.problems = ProceduralProblems("ant", families, sides, density, min_distance)
        super().__init__(maze_map=self.problems.bounding_maze().grid, render_mode=render_mode,
                         width=width, height=height)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        gym.Env.reset(self, seed=seed)
        self.maze, row = self.problems.draw(self.np_random, options)
        self.scenario_name = row.scenario_name
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = self._camera = self._drawer = self._wall_robot = None
        self._inner.close()
        self._build_world()
        self._state_size = mujoco.mj_stateSize(self.model, _INTEGRATION)
        return super().reset(options={"start_cell": row.start_cell, "goal_cell": row.goal_cell,
                                      "start_heading_deg": row.start_deg})
