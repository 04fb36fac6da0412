"""The point mass of gymnasium-robotics' PointMaze as a :class:`~ditree_envs.problem.Robot`.

State (4-D, gymnasium-robotics' ``observation``): ball ``x, y`` and velocity ``vx, vy``.
Action (2-D): the force along x and y in [-1, 1], times the actuators' gear of 100 N.

The dynamics are MuJoCo's for gymnasium-robotics' ``point.xml`` on the open floor, written out in
closed form because they are that simple: a ball of radius 0.1 m and density 1000 kg/m^3
(mass 4/3 pi r^3 rho = 4.19 kg) on two slide joints with damping 1 N s/m, no gravity, and
MuJoCo's Euler integrator at 0.01 s, which treats joint damping implicitly. One env step
(``PointEnv.step``, frame skip 1) first clips each velocity component to [-5, 5] m/s, then steps:

    v' = (m clip(v) + h * 100 u) / (m + h b),    p' = p + h v'

with ``u`` clipped to [-1, 1]. ``tests/ditree_envs/test_point.py`` checks this against MuJoCo
stepping gymnasium-robotics' own env (agreement to 1e-12 over hundreds of steps), so a path
planned with :meth:`PointRobot.propagate` replays in the env. The ball's contact with the floor
is frictionless (``condim=1``) along z, which is no degree of freedom, so it adds no force in the
plane. Contacts with walls are not modelled: the collision test ends any path before one. Its
disc is the ball's radius plus MuJoCo's contact margin (point.xml's 0.002 m), because MuJoCo
starts pushing a geom away once it is within the margin of another: a path the check accepts
never comes close enough to a wall for MuJoCo to add a contact force, so it replays exactly.

Walls are 1 m cells (gymnasium-robotics' ``maze_size_scaling`` for PointMaze), the same cells as
the car's, so the point plans on the car's scenario tables. The local map is world-aligned (the
ball has no heading): 20 x 20 samples at 0.25 m, a 5 m window, since the ball covers about 3 m in
a 64-step policy chunk at its top speed.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .. import kernels
from ..collision import DiscChecker
from ..local_map import LocalMapSampler
from ..maze import Maze
from ..problem import check_batch

STATE_DIM = 4
ACTION_DIM = 2
DT = 0.01               # s, point.xml's timestep (frame skip 1)
BALL_RADIUS = 0.1       # m, point.xml's particle_geom
CONTACT_MARGIN = 0.002  # m, point.xml's geom margin: MuJoCo's contacts act from this distance
COLLISION_RADIUS = BALL_RADIUS + CONTACT_MARGIN  # m, the disc the collision test checks
DENSITY = 1000.0        # kg/m^3, point.xml's default
MASS = 4.0 / 3.0 * math.pi * BALL_RADIUS ** 3 * DENSITY  # kg; MuJoCo's inertiafromgeom
DAMPING = 1.0           # N s/m, point.xml's joint default
GEAR = 100.0            # N per unit action
V_CLIP = 5.0            # m/s per axis, PointEnv._clip_velocity before every step
CELL_SIZE = 1.0         # m, gymnasium-robotics' maze_size_scaling for PointMaze
MAZE_HEIGHT = 0.4       # wall height in cells (gymnasium-robotics' PointMaze)
GOAL_TOLERANCE = 0.45   # m, gymnasium-robotics' PointMaze success radius
LOCAL_MAP_SIZE = 20     # samples per side
LOCAL_MAP_SCALE = 0.25  # m per sample: a 5 m window, world-aligned
ACTION_LOW = -np.ones(ACTION_DIM)
ACTION_HIGH = np.ones(ACTION_DIM)
#: The largest speed component after a step: a clipped 5 m/s pushed by the full force.
V_STEP_MAX = (MASS * V_CLIP + DT * GEAR) / (MASS + DT * DAMPING)


#: The constants the compiled rollout reads (``ditree_envs/_ckernels.c``, ``point_propagate``):
#: the velocity's decay and the action's gain per step, ``DT`` and ``V_CLIP``.
_DECAY = MASS / (MASS + DT * DAMPING)      # the velocity kept per step
_GAIN = DT * GEAR / (MASS + DT * DAMPING)  # the velocity one unit of action adds per step
MODEL_VECTOR = np.array([_DECAY, _GAIN, DT, V_CLIP])
MODEL_VECTOR.flags.writeable = False


def step_scalar(s, u) -> list[float]:
    """One step of :func:`propagate` on plain lists (OMPL's per-state callback)."""
    vx = _DECAY * min(max(s[2], -V_CLIP), V_CLIP) + _GAIN * min(max(u[0], -1.0), 1.0)
    vy = _DECAY * min(max(s[3], -V_CLIP), V_CLIP) + _GAIN * min(max(u[1], -1.0), 1.0)
    return [s[0] + DT * vx, s[1] + DT * vy, vx, vy]


def propagate(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``states[B, 4], actions[B, T, 2] -> [B, T+1, 4]``: row ``t`` after ``t`` env steps."""
    states = np.ascontiguousarray(states, dtype=np.float64)
    actions = np.ascontiguousarray(actions, dtype=np.float64)
    check_batch(states, actions, STATE_DIM, ACTION_DIM)
    out = np.empty((actions.shape[0], actions.shape[1] + 1, STATE_DIM))
    kernels.point_propagate(states, actions, MODEL_VECTOR, actions.shape[0], actions.shape[1], out)
    return out


@lru_cache(maxsize=64)
def _checker(maze: Maze) -> DiscChecker:
    return DiscChecker(maze, COLLISION_RADIUS)


@lru_cache(maxsize=64)
def _sampler(maze: Maze) -> LocalMapSampler:
    return LocalMapSampler(maze, LOCAL_MAP_SIZE, LOCAL_MAP_SCALE)


class PointRobot:
    """gymnasium-robotics' force-actuated ball on 1 m cells (see the module docstring)."""

    name = "point"
    state_dim = STATE_DIM
    action_dim = ACTION_DIM
    dt = DT
    action_low = ACTION_LOW
    action_high = ACTION_HIGH
    goal_tolerance = GOAL_TOLERANCE
    local_map_size = LOCAL_MAP_SIZE
    cell_size = CELL_SIZE
    radius = BALL_RADIUS
    collision_radius = COLLISION_RADIUS
    #: Upper bound of the speed [m/s] (admissible cost-to-go bounds for duration costs).
    max_speed = float(math.hypot(V_STEP_MAX, V_STEP_MAX))

    def propagate(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return propagate(states, actions)

    def in_collision(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        return _checker(maze).collides(s[..., 0], s[..., 1])

    def clearance(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        return _checker(maze).clearance(s[..., 0], s[..., 1])

    def position(self, states: np.ndarray) -> np.ndarray:
        return np.asarray(states)[..., :2]

    def local_map(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        """World-aligned crops ``[B, 20, 20]`` around each state's position."""
        s = np.asarray(states, dtype=np.float64).reshape(-1, self.state_dim)
        return _sampler(maze)(s[:, :2], np.zeros(len(s)))

    def relative_goal(self, states: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The goal relative to the ball, in world axes, ``[..., 2]``."""
        s = np.asarray(states, dtype=np.float64)
        return np.asarray(goal, dtype=np.float64) - s[..., :2]

    def start_state(self, xy, heading_deg: float = 0.0) -> np.ndarray:
        """The ball at rest at ``xy`` (it has no heading: ``heading_deg`` is ignored)."""
        s = np.zeros(self.state_dim)
        s[:2] = xy
        return s

    def sample_states(self, rng: np.random.Generator, xy: np.ndarray) -> np.ndarray:
        n = len(xy)
        return np.column_stack([xy, rng.uniform(-V_CLIP, V_CLIP, (n, 2))])

    def collides_scalar(self, maze: Maze, x: float, y: float) -> bool:
        """Scalar disc test for per-state callbacks (OMPL); same result as in_collision."""
        return _checker(maze).collides_point(x, y)


POINT = PointRobot()


def scalar_hooks(robot: PointRobot, maze: Maze):
    """The point's per-state hooks for OMPL (the registry's ``scalar_hooks``): :func:`step_scalar`
    and the disc test on plain lists; no angle coordinates."""
    collides_scalar = robot.collides_scalar

    def collides(s):
        return collides_scalar(maze, s[0], s[1])

    return step_scalar, collides, ()
