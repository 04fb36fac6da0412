"""The car as a :class:`~ditree_envs.problem.Robot`: dynamics, two-disc footprint, local map."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .. import kernels
from ..collision import DiscChecker
from ..local_map import LocalMapSampler, to_heading_frame
from ..maze import Maze
from . import dynamics

DISC_RADIUS = 0.10     # m; two discs = a 0.35 x 0.2 m capsule
DISC_OFFSET = 0.075    # m ahead of and behind (x, y) along the heading
GOAL_TOLERANCE = 0.5   # m
LOCAL_MAP_SIZE = 20    # samples per side
LOCAL_MAP_SCALE = 0.2  # m per sample (a 4 m x 4 m window, rotated with the car)
CELL_SIZE = 1.0


@lru_cache(maxsize=64)
def _checker(maze: Maze) -> DiscChecker:
    return DiscChecker(maze, DISC_RADIUS)


@lru_cache(maxsize=64)
def _sampler(maze: Maze) -> LocalMapSampler:
    return LocalMapSampler(maze, LOCAL_MAP_SIZE, LOCAL_MAP_SCALE)


class CarRobot:
    """The single-track car of :mod:`ditree_envs.car.dynamics` on 1 m cells."""

    name = "car"
    state_dim = dynamics.STATE_DIM
    action_dim = dynamics.ACTION_DIM
    dt = dynamics.DT
    action_low = dynamics.ACTION_LOW
    action_high = dynamics.ACTION_HIGH
    goal_tolerance = GOAL_TOLERANCE
    local_map_size = LOCAL_MAP_SIZE
    cell_size = CELL_SIZE
    #: Upper bound of the speed from rest [m/s] (admissible cost-to-go bounds for duration costs).
    max_speed = dynamics.terminal_speed()
    #: Actuator states with hard limits: throttle D and steering angle delta (for ``headroom``).
    actuator_limits = {4: dynamics.D_LIMITS, 5: dynamics.DELTA_LIMITS}

    def propagate(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return dynamics.propagate(states, actions)

    @staticmethod
    def disc_centres(states: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x_front, y_front, x_rear, y_rear) of the two footprint discs."""
        s = np.asarray(states, dtype=np.float64)
        c = np.cos(s[..., 2]) * DISC_OFFSET
        si = np.sin(s[..., 2]) * DISC_OFFSET
        return s[..., 0] + c, s[..., 1] + si, s[..., 0] - c, s[..., 1] - si

    def in_collision(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        flat = np.ascontiguousarray(s.reshape(-1, s.shape[-1]))
        out = np.empty(flat.shape[0], dtype=np.bool_)
        kernels.heading_pair_hits(flat, flat.shape[1], DISC_OFFSET, *_checker(maze).kernel_args, out)
        return out.reshape(s.shape[:-1])

    def clearance(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        chk = _checker(maze)
        xf, yf, xr, yr = self.disc_centres(states)
        return np.minimum(chk.clearance(xf, yf), chk.clearance(xr, yr))

    def position(self, states: np.ndarray) -> np.ndarray:
        return np.asarray(states)[..., :2]

    def heading(self, states: np.ndarray) -> np.ndarray:
        return np.asarray(states)[..., 2]

    def local_map(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64).reshape(-1, self.state_dim)
        return _sampler(maze)(s[:, :2], s[:, 2])

    def start_state(self, xy, heading_deg: float = 0.0) -> np.ndarray:
        s = np.zeros(self.state_dim)
        s[:2] = xy
        s[2] = np.radians(heading_deg)
        return s

    def sample_states(self, rng: np.random.Generator, xy: np.ndarray) -> np.ndarray:
        n = len(xy)
        return np.column_stack([
            xy, rng.uniform(-np.pi, np.pi, n), rng.uniform(0.0, 4.0, n),
            rng.uniform(*dynamics.D_LIMITS, n), rng.uniform(*dynamics.DELTA_LIMITS, n)])

    def collides_scalar(self, maze: Maze, x: float, y: float, psi: float) -> bool:
        """Scalar footprint test for per-state callbacks (OMPL); same result as in_collision."""
        chk = _checker(maze)
        c = math.cos(psi) * DISC_OFFSET
        s = math.sin(psi) * DISC_OFFSET
        return chk.collides_point(x + c, y + s) or chk.collides_point(x - c, y - s)

    def relative_goal(self, states: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The goal in the car's frame (forward, left), ``[..., 2]``."""
        s = np.asarray(states, dtype=np.float64)
        return to_heading_frame(np.asarray(goal, dtype=np.float64) - s[..., :2], s[..., 2])


CAR = CarRobot()


def scalar_hooks(robot: CarRobot, maze: Maze):
    """The car's per-state hooks for OMPL (the registry's ``scalar_hooks``): one Euler step of
    :func:`dynamics.step_scalar` and :meth:`CarRobot.collides_scalar`, on plain lists; the heading
    (index 2) is an angle."""
    step_scalar = dynamics.step_scalar
    collides_scalar = robot.collides_scalar

    def step(s, u):
        return step_scalar(s, u[0], u[1])

    def collides(s):
        return collides_scalar(maze, s[0], s[1], s[2])

    return step, collides, (2,)
