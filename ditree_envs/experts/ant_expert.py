"""The ant expert: a CPG trot gait with joint PD tracking, steered along a cell path of the maze.

Three layers, all batched over episodes that advance in lock-step:

1. **Waypoints** (:class:`WaypointFollower`, the way D4RL and Minari drove their ants). A shortest
   4-connected cell path from the start cell to the goal cell, descending the BFS distance field
   of :meth:`Maze.cell_distances` with per-episode random tie-breaking (so equally short routes
   differ between episodes). Each path cell after the start becomes a waypoint at its centre plus
   uniform noise of +-``waypoint_noise`` m per axis; the last waypoint is the exact goal. The
   follower has memory: it advances when the torso comes within ``switch_radius`` of the current
   waypoint, never aims behind the path cell the torso is in, and replans from the current cell
   if noise pushes the ant off the path.
2. **Steering** (:meth:`CPGController.steer`). The travel direction aims at a carrot
   ``lookahead`` metres along the segment from the previous waypoint to the current one, past the
   torso's projection on it (so the ant keeps to the corridor's centre line instead of cutting
   toward the waypoint from wherever noise put it), bent against the torso's velocity across that
   direction (``drift_gain``, which damps the sideways momentum a corner leaves), and pushed away
   from walls along the gradient of the torso disc's clearance once it drops below
   ``wall_margin`` (``wall_gain``). It is then low-pass filtered in the world frame
   (``smoothing`` per step) and rotated into the torso's yaw frame as ``d``.
3. **Gait** (:class:`CPGController`). One phase ``phi`` runs at ``freq``; legs 1 and 3 (a diagonal
   pair) use ``phi``, legs 2 and 4 ``phi + pair_phase`` (a trot near pi). With ``t_i`` / ``r_i``
   leg i's tangential (counter-clockwise) and radial unit vectors (legs at 45, 135, 225, 315 deg)
   and ``w`` the torso's yaw rate, the joint targets are

   * hip_i  = a · hip_amp · clip(d·t_i − turn_gain · w, −1.5, 1.5) · cos(psi_i + delta)
   * ankle_i = s_i · clip(ank0 − a · lift · max(0, −sin psi_i) + a · radial_gain · (d·r_i) · sin psi_i,
     30 deg, 70 deg), with s_i the side's sign

   so the stance stroke of every leg pushes along ``d`` (the body is 4-fold symmetric, so the gait
   is omnidirectional and never needs to turn), the swing half-cycle lifts the foot, and the yaw
   term damps spinning. The amplitude ``a`` is the product of a tilt reflex,
   ``sqrt(clip((u_z − tilt_low) / (1 − tilt_low), 0, 1))`` with ``u_z`` the world-z component of the
   torso's up axis (a tilting ant stops pushing and stands on its ankles), and an arrival ramp
   ``clip(dist / arrive_radius, arrive_min, 1)`` toward the final goal. A PD law turns targets into
   torques, ``clip(kp (q* − q) − kd q', −1, 1)``, in the actuators' order.

The sixteen parameters (:class:`GaitParams`) were tuned by CMA-ES on maze episodes
(``benchmarks/tune_ant_expert.py``; the two wall-term ones picked by evaluation) and ship in
``ditree_envs/assets/ant_expert_params.json``; docs/ant_expert.md has the figures.

Action noise ("diverse", as D4RL and Minari): Gaussian ``N(0, action_noise^2)`` added to the PD
torques, then clipped to [-1, 1]; the stored actions are the noisy ones actually executed, rounded
to float32 (the env's action dtype) before simulation, so they replay bit for bit.

Simulation: one private MuJoCo ``MjData`` per episode on the open-floor ant model of
:class:`~ditree_envs.ant.robot.AntRobot`, stepped five MuJoCo steps per action (the model's solver
warm start is off, :func:`~ditree_envs.ant.robot.configure_model`), so an episode's states
equal ``ANT.propagate(start, actions)`` exactly (and ``AntMazeEnv.step`` after ``reset``,
until a wall would be touched, which the 1.2 m disc test forbids). Each step the project's own
test (:meth:`AntRobot.in_collision`: torso disc against the grid, flipped, or not finite) ends
the episode, as does reaching the goal within
``success_radius`` (0.5 m by default, the paper's truncation radius for training data, tighter
than the planner's 1.8 m, so the data shows the ant arriving, slowing down on the arrival ramp).
"""

from __future__ import annotations

import json
import re
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from ..ant.robot import ANT, DT, FRAME_SKIP, NQ, STATE_DIM, AntRobot
from ..collision import DiscChecker
from ..maze import Maze
from ..registration import ANT_MAX_STEPS
from ..scenarios import TRAIN_MAP

DEFAULT_ANT_DATASET_ID = "ditree/antmaze-train-expert-v0"
PARAMS_FILE = "ant_expert_params.json"

LEG_AZIMUTH = np.radians([45.0, 135.0, 225.0, 315.0])
RADIAL = np.stack([np.cos(LEG_AZIMUTH), np.sin(LEG_AZIMUTH)], axis=1)     # [4, 2]
TANGENT = np.stack([-np.sin(LEG_AZIMUTH), np.cos(LEG_AZIMUTH)], axis=1)   # [4, 2], CCW
ANKLE_SIGN = np.array([1.0, -1.0, -1.0, 1.0])   # ankle ranges [30, 70] deg (legs 1, 4), [-70, -30] (2, 3)
PAIR = np.array([0.0, 1.0, 0.0, 1.0])           # legs 2 and 4 run pair_phase behind legs 1 and 3
ANKLE_MIN, ANKLE_MAX = np.radians(30.0), np.radians(70.0)
HINGES = slice(7, NQ)                            # hinge angles in the state, h1 a1 h2 a2 h3 a3 h4 a4
HINGE_RATES = slice(NQ + 6, STATE_DIM)
YAW_RATE = NQ + 5                                # body-frame angular velocity about the torso's z
#: actuator j drives hinge ACTUATOR_HINGE[j] (ant.xml lists hip_4, ankle_4 first)
ACTUATOR_HINGE = np.array([6, 7, 0, 1, 2, 3, 4, 5])


# --- parameters ------------------------------------------------------------------------------
@dataclass(frozen=True)
class GaitParams:
    """Steering and gait (module docstring has the formulas). Angles in rad, gains in action units.

    The defaults are the hand-set starting point of the tuning; :meth:`load` gives the tuned set.
    """

    freq: float = 2.4            # Hz, gait frequency
    hip_amp: float = 0.64        # rad, hip stroke amplitude
    lift: float = 0.59           # rad, ankle lift in the swing half-cycle
    ank0: float = 0.78           # rad, stance ankle angle (larger pushes the foot down)
    kp: float = 1.9              # action per rad of joint error (1 = 150 N m)
    kd: float = 0.14             # action per rad/s of joint rate
    delta: float = 0.92          # rad, phase lead of the hip stroke over the lift
    pair_phase: float = 4.14     # rad, phase of legs 2/4 behind legs 1/3
    radial_gain: float = 0.27    # rad, radial ankle modulation along the travel direction
    turn_gain: float = 0.0       # stroke per rad/s of yaw rate (yaw damping)
    smoothing: float = 0.2       # per-step low-pass weight of the travel direction
    tilt_low: float = 0.5        # up-axis z at which the tilt reflex has cut the gait to zero
    lookahead: float = 1.5       # m, carrot distance along the segment to the waypoint
    drift_gain: float = 0.5      # s/m, steer against the velocity across the travel direction
    wall_gain: float = 0.0       # steer away from walls, per unit of (margin - clearance) / margin
    wall_margin: float = 0.4     # m, torso-disc clearance below which walls push back

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in self.names()])

    @classmethod
    def from_vector(cls, x: Sequence[float]) -> GaitParams:
        return cls(**{n: float(v) for n, v in zip(cls.names(), x)})

    @classmethod
    def load(cls, path: str | Path | None = None) -> GaitParams:
        """The parameters in a JSON file (``{"params": {...}}``); the shipped tuned set by default."""
        if path is None:
            text = (resources.files("ditree_envs") / "assets" / PARAMS_FILE).read_text()
        else:
            text = Path(path).read_text()
        data = json.loads(text)
        params = data.get("params", data)
        unknown = set(params) - set(cls.names())
        if unknown:
            raise ValueError(f"unknown gait parameter(s) {sorted(unknown)}; known: {cls.names()}")
        return cls(**{k: float(v) for k, v in params.items()})


@dataclass(frozen=True)
class AntExpertConfig:
    """Everything but the gait: waypoints, noise, termination and what is kept for data."""

    action_noise: float = 0.2       # std of Gaussian torque noise (0.2: D4RL/Minari "diverse")
    switch_radius: float = 0.6      # m, advance to the next waypoint within this distance
    waypoint_noise: float = 0.1     # m, uniform +- offset of intermediate waypoints (Minari: 0.1)
    success_radius: float = 0.5     # m, the episode ends (success) this close to the exact goal
    arrive_radius: float = 1.5      # m, the gait amplitude ramps down inside this goal distance
    arrive_min: float = 0.4         # smallest amplitude of the arrival ramp
    random_heading: bool = True     # start yaw uniform in [0, 360) deg, else 0 (the env's default)
    min_path_cells: int = 1         # grid steps from start cell to goal cell, at least
    max_path_cells: int | None = None  # at most (None: any)
    cut_margin: int = 20            # steps dropped before a collision or flip (1 s of approach)
    min_keep_steps: int = 20        # a cut episode shorter than this after the cut is dropped

    def __post_init__(self) -> None:
        if self.action_noise < 0 or self.waypoint_noise < 0:
            raise ValueError("action_noise and waypoint_noise must be >= 0")
        if self.switch_radius <= 0 or self.success_radius <= 0 or self.arrive_radius <= 0:
            raise ValueError("switch_radius, success_radius and arrive_radius must be > 0")
        if not 0.0 <= self.arrive_min <= 1.0:
            raise ValueError("arrive_min must be in [0, 1]")
        if self.min_path_cells < 1 or (self.max_path_cells is not None
                                       and self.max_path_cells < self.min_path_cells):
            raise ValueError("need 1 <= min_path_cells <= max_path_cells")
        if self.cut_margin < 0 or self.min_keep_steps < 1:
            raise ValueError("cut_margin must be >= 0 and min_keep_steps >= 1")


def _param_arrays(params: GaitParams | Sequence[GaitParams], n: int) -> dict[str, np.ndarray]:
    """``{name: [n] array}`` from one parameter set or one per episode."""
    if isinstance(params, GaitParams):
        params = [params] * n
    if len(params) != n:
        raise ValueError(f"got {len(params)} parameter sets for {n} episodes")
    return {k: np.array([getattr(p, k) for p in params], dtype=np.float64) for k in GaitParams.names()}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


# --- the gait --------------------------------------------------------------------------------
class CPGController:
    """The CPG + PD controller for a batch of ants (one parameter set each, or one for all).

    Args:
        params: a :class:`GaitParams`, or a sequence with one per ant (CMA-ES evaluates a whole
            population in one batch).
        n: number of ants.
        phase0: initial gait phase per ant [rad] (default 0).
    """

    def __init__(self, params: GaitParams | Sequence[GaitParams], n: int,
                 phase0: np.ndarray | None = None, maze: Maze | None = None):
        self.n = int(n)
        self.walls = None if maze is None else DiscChecker(maze, ANT.torso_radius)
        self.p = _param_arrays(params, self.n)
        self.phase = np.zeros(self.n) if phase0 is None else np.asarray(phase0, dtype=np.float64).copy()
        self.direction = np.full((self.n, 2), np.nan)   # filtered world travel direction

    def steer(self, states: np.ndarray, targets: np.ndarray, anchors: np.ndarray) -> np.ndarray:
        """The unfiltered world travel direction ``[n, 2]``: toward a carrot ``lookahead`` metres
        along the segment ``anchor -> target`` past the torso's projection (never beyond the
        target), bent against the velocity across that direction (``drift_gain``)."""
        p = self.p
        xy = states[:, :2]
        seg = targets - anchors
        length = np.linalg.norm(seg, axis=1)
        u = seg / np.maximum(length, 1e-9)[:, None]
        along = np.clip(np.einsum("ij,ij->i", xy - anchors, u), 0.0, length)
        carrot = anchors + u * np.minimum(along + p["lookahead"], length)[:, None]
        carrot = np.where((length > 1e-6)[:, None], carrot, targets)
        raw = _unit(carrot - xy)
        v = states[:, NQ:NQ + 2]   # world-frame linear velocity of the torso
        across = v - np.einsum("ij,ij->i", v, raw)[:, None] * raw
        d = raw - p["drift_gain"][:, None] * across
        if self.walls is not None and np.any(p["wall_gain"] > 0):
            x, y = xy[:, 0], xy[:, 1]
            h = 0.05
            clr = self.walls.clearance(x, y)
            grad = np.stack([self.walls.clearance(x + h, y) - self.walls.clearance(x - h, y),
                             self.walls.clearance(x, y + h) - self.walls.clearance(x, y - h)], axis=1)
            push = p["wall_gain"] * np.clip((p["wall_margin"] - clr) / p["wall_margin"], 0.0, 1.0)
            d = _unit(d) + push[:, None] * _unit(grad)
        return _unit(d)

    def __call__(self, states: np.ndarray, targets: np.ndarray, anchors: np.ndarray | None = None,
                 amplitude: np.ndarray | float = 1.0) -> np.ndarray:
        """Torques ``[n, 8]`` in actuator order, then advance the phase by one step.

        Args:
            states: ``[n, 29]`` ant states.
            targets: ``[n, 2]`` world waypoints.
            anchors: ``[n, 2]`` where each ant's segment to its waypoint starts (the previous
                waypoint); ``None`` aims straight at the waypoints.
            amplitude: ``[n]`` or scalar gait amplitude in [0, 1] (the arrival ramp); the tilt
                reflex multiplies it.
        """
        p = self.p
        s = np.asarray(states, dtype=np.float64)
        raw = self.steer(s, targets, s[:, :2] if anchors is None else anchors)
        fresh = np.isnan(self.direction[:, 0])
        d = np.where(fresh[:, None], raw, self.direction + p["smoothing"][:, None] * (raw - self.direction))
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        self.direction = d
        yaw = AntRobot.heading(s)
        c, sn = np.cos(yaw), np.sin(yaw)
        body = np.stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]], axis=1)
        along = body @ TANGENT.T     # [n, 4] d . t_i
        radial = body @ RADIAL.T     # [n, 4] d . r_i

        up = AntRobot.up_z(s)
        tilt = np.sqrt(np.clip((up - p["tilt_low"]) / np.maximum(1.0 - p["tilt_low"], 1e-6), 0.0, 1.0))
        amp = tilt * amplitude

        psi = self.phase[:, None] + p["pair_phase"][:, None] * PAIR[None, :]
        turn = -p["turn_gain"][:, None] * s[:, YAW_RATE, None]
        hip = (amp * p["hip_amp"])[:, None] * np.clip(along + turn, -1.5, 1.5) \
            * np.cos(psi + p["delta"][:, None])
        sin = np.sin(psi)
        ankle = p["ank0"][:, None] - (amp * p["lift"])[:, None] * np.maximum(0.0, -sin) \
            + (amp * p["radial_gain"])[:, None] * radial * sin
        ankle = ANKLE_SIGN * np.clip(ankle, ANKLE_MIN, ANKLE_MAX)

        target = np.empty((self.n, 8))
        target[:, 0::2] = hip
        target[:, 1::2] = ankle
        q = s[:, HINGES]
        qd = s[:, HINGE_RATES]
        torque = np.clip(p["kp"][:, None] * (target - q) - p["kd"][:, None] * qd, -1.0, 1.0)
        self.phase = np.mod(self.phase + 2.0 * np.pi * p["freq"] * DT, 2.0 * np.pi)
        return torque[:, ACTUATOR_HINGE]


# --- waypoints -------------------------------------------------------------------------------
def cell_path(maze: Maze, start_cell, goal_cell, rng: np.random.Generator | None = None,
              dist: np.ndarray | None = None) -> np.ndarray:
    """A shortest 4-connected cell path ``[K, 2]`` (start first, goal last).

    Descends the BFS distance field to the goal; ties (equally short routes) are broken at random
    with ``rng``, or by a fixed neighbour order without one.

    Raises:
        ValueError: the goal cannot be reached from the start.
    """
    goal = maze.check_free_cell(goal_cell, "goal")
    start = maze.check_free_cell(start_cell, "start")
    if dist is None:
        dist = maze.cell_distances(goal)
    if not np.isfinite(dist[start]):
        raise ValueError(f"goal cell {goal} is not reachable from {start} in map {maze.name!r}")
    path = [start]
    r, c = start
    while dist[r, c] > 0:
        nxt = [(r + dr, c + dc) for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))
               if dist[r + dr, c + dc] == dist[r, c] - 1]   # the border is walls: never out of range
        r, c = nxt[0] if rng is None or len(nxt) == 1 else nxt[rng.integers(len(nxt))]
        path.append((r, c))
    return np.array(path, dtype=np.int64)


def waypoints_from_path(maze: Maze, path: np.ndarray, goal_xy: np.ndarray, noise: float,
                        rng: np.random.Generator | None) -> np.ndarray:
    """Waypoints ``[K-1, 2]``: the centres of ``path[1:]`` plus uniform +-``noise`` m, and the exact
    goal last (a one-cell path gives just the goal)."""
    wp = maze.cell_to_world(path[1:]).reshape(-1, 2)
    if noise > 0 and len(wp) > 1 and rng is not None:
        wp[:-1] += rng.uniform(-noise, noise, (len(wp) - 1, 2))
    if len(wp) == 0:
        return np.asarray(goal_xy, dtype=np.float64)[None].copy()
    wp[-1] = goal_xy
    return wp


class WaypointFollower:
    """Waypoints with memory for a batch of episodes (Minari's scheme; module docstring).

    Args:
        maze: the map.
        paths: per episode, its initial cell path (start first).
        goals: ``[B, 2]`` exact goals (world).
        rngs: per episode, the generator for waypoint noise and tie-breaking on replanning.
        switch_radius, noise: see :class:`AntExpertConfig`.
    """

    def __init__(self, maze: Maze, paths: Sequence[np.ndarray], goals: np.ndarray,
                 rngs: Sequence[np.random.Generator], switch_radius: float, noise: float):
        self.maze = maze
        self.goals = np.asarray(goals, dtype=np.float64)
        self.rngs = list(rngs)
        self.switch_radius = float(switch_radius)
        self.noise = float(noise)
        self._dist: dict[tuple[int, int], np.ndarray] = {}
        self.paths: list[np.ndarray] = []
        self.waypoints: list[np.ndarray] = []
        self.anchors: list[np.ndarray] = []    # per waypoint, where its segment starts
        self._where: list[dict[tuple[int, int], int]] = []
        self.index = np.zeros(len(paths), dtype=np.int64)
        self.replans = np.zeros(len(paths), dtype=np.int64)
        for b, path in enumerate(paths):
            self._set_path(b, np.asarray(path, dtype=np.int64))

    def _set_path(self, b: int, path: np.ndarray) -> None:
        wp = waypoints_from_path(self.maze, path, self.goals[b], self.noise, self.rngs[b])
        anchors = np.concatenate([self.maze.cell_to_world(path[0])[None], wp[:-1]])
        where = {(int(r), int(c)): k for k, (r, c) in enumerate(path)}
        if b < len(self.paths):
            self.paths[b], self.waypoints[b], self.anchors[b], self._where[b] = path, wp, anchors, where
        else:
            self.paths.append(path)
            self.waypoints.append(wp)
            self.anchors.append(anchors)
            self._where.append(where)
        self.index[b] = 0

    def _goal_dist(self, goal_cell: tuple[int, int]) -> np.ndarray:
        if goal_cell not in self._dist:
            self._dist[goal_cell] = self.maze.cell_distances(goal_cell)
        return self._dist[goal_cell]

    def update(self, xy: np.ndarray, active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance each episode's waypoint for torso positions ``xy[B, 2]``.

        Returns:
            ``(targets[B, 2], anchors[B, 2], final[B])``: the current waypoints, where their
            segments start (the previous waypoint, or the path's first cell centre), and whether
            each waypoint is the goal.
        """
        xy = np.asarray(xy, dtype=np.float64)
        cells = self.maze.world_to_cell(np.nan_to_num(xy))   # NaN only on ended (diverged) episodes
        targets = np.empty((len(self.paths), 2))
        anchors = np.empty((len(self.paths), 2))
        final = np.zeros(len(self.paths), dtype=bool)
        for b in range(len(self.paths)):
            if active is None or active[b]:
                cell = (int(cells[b, 0]), int(cells[b, 1]))
                k = self._where[b].get(cell)
                if k is None and self.maze.cell_free(cell):
                    goal_cell = tuple(int(v) for v in self.paths[b][-1])
                    path = cell_path(self.maze, cell, goal_cell, self.rngs[b], self._goal_dist(goal_cell))
                    self._set_path(b, path)
                    self.replans[b] += 1
                elif k is not None and k - 1 > self.index[b]:
                    self.index[b] = k - 1
                wp = self.waypoints[b]
                last = len(wp) - 1
                while self.index[b] < last and np.hypot(*(xy[b] - wp[self.index[b]])) < self.switch_radius:
                    self.index[b] += 1
            targets[b] = self.waypoints[b][self.index[b]]
            anchors[b] = self.anchors[b][self.index[b]]
            final[b] = self.index[b] == len(self.waypoints[b]) - 1
        return targets, anchors, final


# --- episodes --------------------------------------------------------------------------------
@dataclass
class EpisodePlan:
    """What is drawn for one episode before it is simulated."""

    attempt: int
    seed: int
    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    start_xy: np.ndarray         # world (x, y) of the start cell centre
    heading_deg: float
    path_cells: np.ndarray       # [K, 2] initial cell path
    phase0: float                # rad, initial gait phase
    noise: np.ndarray            # [max_steps, 8] action noise (already scaled)
    follower_rng: np.random.Generator

    @property
    def start_state(self) -> np.ndarray:
        """The ant at rest in ant.xml's pose at the start cell centre, turned to ``heading_deg``."""
        return ANT.start_state(self.start_xy, self.heading_deg)


@dataclass
class AntEpisode:
    """A simulated episode: ``states[T+1, 29]`` (row 0 the start) and ``actions[T, 8]`` (float32).

    ``outcome`` is ``"success"`` (within ``success_radius`` of the goal at the last state),
    ``"collision"`` (torso disc against a wall), ``"flip"`` (upside down or diverged) or
    ``"timeout"``. For a collision or flip the last state is the first invalid one.
    """

    plan: EpisodePlan
    goal: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    outcome: str
    replans: int = 0

    @property
    def steps(self) -> int:
        return len(self.actions)

    def clean(self, cut_margin: int) -> tuple[np.ndarray, np.ndarray]:
        """The part to keep as data: the whole episode unless it ended in a collision or flip;
        then the states before the first invalid one, less the last ``cut_margin`` steps."""
        if self.outcome in ("success", "timeout"):
            return self.states, self.actions
        t = max(self.steps - 1 - cut_margin, 0)   # states[:steps] are valid
        return self.states[:t + 1], self.actions[:t]

    @property
    def path_length(self) -> float:
        """Metres along the initial cell path, centre to centre (start cell to goal cell)."""
        return float((len(self.plan.path_cells) - 1) * ANT.cell_size)


def episode_seed(seed: int, attempt: int) -> np.random.SeedSequence:
    """The seed sequence of attempt ``attempt`` under master seed ``seed``."""
    return np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(attempt)])


def plan_episode(maze: Maze, config: AntExpertConfig, seed: int, attempt: int, max_steps: int,
                 start_cell=None, goal_cell=None) -> EpisodePlan:
    """Draw an episode: start and goal cells (unless given), start yaw, cell path, phase, noise."""
    ss = episode_seed(seed, attempt)
    plan_ss, noise_ss, follow_ss = ss.spawn(3)
    rng = np.random.default_rng(plan_ss)
    free = maze.free_cells()
    if start_cell is None:
        start_cell = tuple(int(v) for v in free[rng.integers(len(free))])
    start_cell = maze.check_free_cell(start_cell, "start")
    if goal_cell is None:
        d = maze.cell_distances(start_cell)   # 4-connected distances are symmetric
        hi = np.inf if config.max_path_cells is None else config.max_path_cells
        ok = [tuple(int(v) for v in c) for c in free if config.min_path_cells <= d[c[0], c[1]] <= hi]
        if not ok:
            raise ValueError(f"no goal cell {config.min_path_cells}..{hi} cells from {start_cell}")
        goal_cell = ok[rng.integers(len(ok))]
    goal_cell = maze.check_free_cell(goal_cell, "goal")
    heading = float(rng.uniform(0.0, 360.0)) if config.random_heading else 0.0
    path = cell_path(maze, start_cell, goal_cell, rng)
    phase0 = float(rng.uniform(0.0, 2.0 * np.pi))
    noise = np.random.default_rng(noise_ss).normal(0.0, 1.0, (max_steps, 8)) * config.action_noise
    return EpisodePlan(attempt=int(attempt), seed=int(ss.generate_state(1)[0]), start_cell=start_cell,
                       goal_cell=goal_cell, start_xy=maze.cell_to_world(start_cell), heading_deg=heading,
                       path_cells=path, phase0=phase0, noise=noise,
                       follower_rng=np.random.default_rng(follow_ss))


class _Simulators:
    """One MuJoCo data per episode on the open-floor ant, so a trajectory equals one
    ``ANT.propagate`` call over the whole action sequence (or several: the model has no warm start)."""

    def __init__(self, starts: np.ndarray):
        self.model = _model()
        self.datas = []
        for s in starts:
            d = mujoco.MjData(self.model)
            d.qpos[:] = s[:NQ]
            d.qvel[:] = s[NQ:]
            self.datas.append(d)

    def step(self, b: int, action: np.ndarray, out: np.ndarray) -> None:
        """Step episode ``b`` by one action into ``out[29]``; NaN where MuJoCo found the simulation
        diverging and reset it (its clock restarts), as :meth:`AntRobot.propagate` reports it."""
        d = self.datas[b]
        t0 = d.time
        d.ctrl[:] = action
        mujoco.mj_step(self.model, d, nstep=FRAME_SKIP)
        if d.time < t0 + 0.5 * DT:
            out[:] = np.nan
            return
        out[:NQ] = d.qpos
        out[NQ:] = d.qvel


_MODEL: list[mujoco.MjModel] = []


def _model() -> mujoco.MjModel:
    if not _MODEL:
        _MODEL.append(AntRobot().model)   # a private copy of the planners' open-floor model
    return _MODEL[0]


def rollout(maze: Maze, plans: Sequence[EpisodePlan], params: GaitParams | Sequence[GaitParams],
            config: AntExpertConfig, max_steps: int,
            on_end: Callable[[int, str], None] | None = None) -> list[AntEpisode]:
    """Simulate the episodes of ``plans`` in lock-step (one gait parameter set, or one per plan).

    Each ends on success, collision, flip or after ``max_steps`` steps; ``on_end(b, outcome)`` is
    called as each ends.
    """
    B = len(plans)
    if B == 0:
        return []
    goals = np.stack([maze.cell_to_world(p.goal_cell) for p in plans])
    states = np.stack([p.start_state for p in plans])
    traj = np.empty((B, max_steps + 1, STATE_DIM))
    acts = np.empty((B, max_steps, 8), dtype=np.float32)
    traj[:, 0] = states
    ctrl = CPGController(params, B, np.array([p.phase0 for p in plans]), maze)
    follower = WaypointFollower(maze, [p.path_cells for p in plans], goals,
                                [p.follower_rng for p in plans], config.switch_radius,
                                config.waypoint_noise)
    sims = _Simulators(states)
    active = np.ones(B, dtype=bool)
    length = np.full(B, max_steps)
    outcome = ["timeout"] * B
    noise = np.stack([p.noise[:max_steps] for p in plans])
    if noise.shape[1] < max_steps:
        raise ValueError(f"plans were drawn for {noise.shape[1]} steps, fewer than max_steps={max_steps}")
    for t in range(max_steps):
        targets, anchors, final = follower.update(states[:, :2], active)
        goal_dist = np.hypot(*(goals - states[:, :2]).T)
        amp = np.where(final, np.clip(goal_dist / config.arrive_radius, config.arrive_min, 1.0), 1.0)
        u = ctrl(states, targets, anchors, amp)
        a = np.clip(u + noise[:, t], -1.0, 1.0).astype(np.float32)
        idx = np.flatnonzero(active)
        for b in idx:
            sims.step(b, a[b], states[b])
        acts[idx, t] = a[idx]
        traj[idx, t + 1] = states[idx]
        bad = ANT.in_collision(maze, states[idx])
        flipped = ~(AntRobot.up_z(states[idx]) >= 0.0)   # NaN counts as flipped
        done_goal = ~bad & (np.hypot(*(goals[idx] - states[idx, :2]).T) < config.success_radius)
        for j, b in enumerate(idx):
            if bad[j] or done_goal[j]:
                active[b] = False
                length[b] = t + 1
                outcome[b] = "success" if done_goal[j] else ("flip" if flipped[j] else "collision")
                if on_end is not None:
                    on_end(int(b), outcome[b])
        if not active.any():
            break
    if on_end is not None:
        for b in np.flatnonzero(active):
            on_end(int(b), "timeout")
    return [AntEpisode(plan=plans[b], goal=goals[b], states=traj[b, :length[b] + 1].copy(),
                       actions=acts[b, :length[b]].copy(), outcome=outcome[b],
                       replans=int(follower.replans[b])) for b in range(B)]


# --- generation ------------------------------------------------------------------------------
OUTCOMES = ("success", "collision", "flip", "timeout")


@dataclass
class AntReport:
    """Counts of a generator or evaluation run."""

    attempts: int = 0
    outcomes: Counter = field(default_factory=Counter)   # outcome -> episodes
    kept: int = 0
    steps: int = 0                                       # kept steps
    dropped: Counter = field(default_factory=Counter)    # reason -> count (cut episodes too short)
    cut: int = 0                                         # kept episodes that were cut
    sim_steps: int = 0                                   # every simulated step
    planar_speed_sum: float = 0.0                        # sum over simulated steps of |v_xy|
    path_speed: list = field(default_factory=list)       # per success: path length / time
    success_steps: list = field(default_factory=list)    # per success: steps to the goal

    def add(self, ep: AntEpisode) -> None:
        self.attempts += 1
        self.outcomes[ep.outcome] += 1
        self.sim_steps += ep.steps
        v = ep.states[1:, NQ:NQ + 2]
        self.planar_speed_sum += float(np.nansum(np.hypot(v[:, 0], v[:, 1])))
        if ep.outcome == "success":
            self.path_speed.append(ep.path_length / (ep.steps * DT))
            self.success_steps.append(ep.steps)

    def rate(self, outcome: str) -> float:
        return self.outcomes[outcome] / self.attempts if self.attempts else 0.0

    def as_dict(self) -> dict:
        n = max(self.attempts, 1)
        return {"attempts": self.attempts, "kept": self.kept, "steps": self.steps, "cut": self.cut,
                "outcomes": {k: self.outcomes[k] for k in OUTCOMES},
                "success_rate": self.rate("success"), "flip_rate": self.rate("flip"),
                "collision_rate": self.rate("collision"), "timeout_rate": self.rate("timeout"),
                "mean_planar_speed": self.planar_speed_sum / max(self.sim_steps, 1),
                "mean_path_speed": float(np.mean(self.path_speed)) if self.path_speed else 0.0,
                "mean_success_steps": float(np.mean(self.success_steps)) if self.success_steps else 0.0,
                "mean_episode_steps": self.sim_steps / n,
                "dropped": dict(self.dropped)}

    def summary(self) -> str:
        d = self.as_dict()
        return (f"{d['attempts']} episodes: success {100 * d['success_rate']:.1f} %, flip "
                f"{100 * d['flip_rate']:.1f} %, wall collision {100 * d['collision_rate']:.1f} %, "
                f"timeout {100 * d['timeout_rate']:.1f} %; mean torso speed "
                f"{d['mean_planar_speed']:.2f} m/s, "
                f"path speed of successes {d['mean_path_speed']:.2f} m/s, mean length "
                f"{d['mean_episode_steps']:.0f} steps ({d['mean_success_steps']:.0f} to the goal)")


def generate(maze: Maze, n_episodes: int, seed: int, params: GaitParams | None = None,
             config: AntExpertConfig | None = None, max_steps: int = 1000, batch_size: int = 64,
             max_attempts: int | None = None, report: AntReport | None = None,
             progress: Callable[[str], None] | None = None) -> Iterator[list[AntEpisode]]:
    """Yield batches of kept episodes until ``n_episodes`` have been kept.

    Kept: every success and timeout, and every collision or flip whose clean part
    (:meth:`AntEpisode.clean`) has at least ``config.min_keep_steps`` steps. Attempt ``k`` draws
    everything from :func:`episode_seed` ``(seed, k)`` and the first ``n_episodes`` kept episodes in
    attempt order are returned, so a seed gives the same episodes for any batch size.

    Raises:
        ValueError: ``n_episodes``, ``max_steps`` or ``batch_size`` below 1.
        RuntimeError: more than ``max_attempts`` (default ``2 n + 50``) attempts needed.
    """
    if n_episodes < 1 or max_steps < 1 or batch_size < 1:
        raise ValueError("n_episodes, max_steps and batch_size must all be >= 1")
    params = params or GaitParams.load()
    config = config or AntExpertConfig()
    report = report if report is not None else AntReport()
    max_attempts = 2 * n_episodes + 50 if max_attempts is None else max_attempts
    attempt = 0
    while report.kept < n_episodes:
        if attempt >= max_attempts:
            raise RuntimeError(f"only {report.kept} of {n_episodes} episodes kept in {attempt} attempts; "
                               f"outcomes {dict(report.outcomes)}")
        need = n_episodes - report.kept
        n = min(batch_size, max_attempts - attempt, need + max(1, need // 10))
        plans = [plan_episode(maze, config, seed, attempt + i, max_steps) for i in range(n)]
        attempt += n
        episodes = rollout(maze, plans, params, config, max_steps,
                           None if progress is None else (lambda _b, outcome: progress(outcome)))
        kept = []
        for ep in episodes:
            if report.kept + len(kept) == n_episodes:
                break
            report.add(ep)
            states, _ = ep.clean(config.cut_margin)
            if ep.outcome in ("collision", "flip"):
                if len(states) - 1 < config.min_keep_steps:
                    report.dropped[f"short-{ep.outcome}"] += 1
                    continue
                report.cut += 1
            kept.append(ep)
            report.steps += len(states) - 1
        report.kept += len(kept)
        if kept:
            yield kept


def evaluate(maze: Maze, n_episodes: int, seed: int, params: GaitParams | None = None,
             config: AntExpertConfig | None = None, max_steps: int = 1000,
             batch_size: int = 64) -> AntReport:
    """Run ``n_episodes`` random start/goal episodes and count outcomes (nothing is kept)."""
    params = params or GaitParams.load()
    config = config or AntExpertConfig()
    report = AntReport()
    for first in range(0, n_episodes, batch_size):
        plans = [plan_episode(maze, config, seed, k, max_steps)
                 for k in range(first, min(first + batch_size, n_episodes))]
        for ep in rollout(maze, plans, params, config, max_steps):
            report.add(ep)
    return report


# --- datasets --------------------------------------------------------------------------------
CHUNK = 16   # the ant's action chunk (pred_horizon): an episode of T steps gives T - 16 + 1 windows


def default_ant_dataset_id(map_name: str) -> str:
    """``ditree/antmaze-train-expert-v0`` on the training maze, ``ditree/antmaze-<map>-expert-v0`` else."""
    if map_name == TRAIN_MAP:
        return DEFAULT_ANT_DATASET_ID
    slug = re.sub(r"[^\w-]+", "_", Path(map_name).stem).strip("_").lower() or "custom"
    return f"ditree/antmaze-{slug}-expert-v0"


def ant_env_spec(map_name: str):
    """The spec ``recover_environment()`` rebuilds: ``AntMaze-Train-v0`` or ``AntMaze-v0`` on the map."""
    import dataclasses

    import gymnasium as gym

    import ditree_envs  # noqa: F401  (registers the ids)

    if map_name == TRAIN_MAP:
        return gym.spec("AntMaze-Train-v0")
    return dataclasses.replace(gym.spec("AntMaze-v0"), kwargs={"maze_map": map_name})


def ant_episode_buffer(ep: AntEpisode, maze: Maze, index: int, cut_margin: int):
    """The Minari :class:`EpisodeBuffer` of an episode's clean part, observed as AntMazeEnv does.

    ``rewards`` are 0 except 1 on the step that reaches the goal (``success_radius``), which also
    terminates; a cut (collision or flip) or timed-out episode ends truncated instead. ``infos``
    mirror the env's keys (T+1 rows): ``success`` (True on the last row of a success),
    ``collision`` and ``flipped`` (never True: the invalid states are cut), ``distance_to_goal``.
    """
    from minari.data_collector import EpisodeBuffer

    s, a = ep.clean(cut_margin)
    T = len(a)
    success = np.zeros(T + 1, dtype=bool)
    rewards = np.zeros(T)
    terminations = np.zeros(T, dtype=bool)
    truncations = np.zeros(T, dtype=bool)
    if ep.outcome == "success":
        success[-1] = True
        rewards[-1] = 1.0
        terminations[-1] = True
    else:
        truncations[-1] = True
    obs = {"observation": s[:, 2:].copy(), "achieved_goal": s[:, :2].copy(),
           "desired_goal": np.tile(ep.goal, (T + 1, 1)),
           "local_map": ANT.local_map(maze, s).astype(np.float32)}
    infos = {"success": success, "collision": np.zeros(T + 1, dtype=bool),
             "flipped": np.zeros(T + 1, dtype=bool),
             "distance_to_goal": np.hypot(s[:, 0] - ep.goal[0], s[:, 1] - ep.goal[1])}
    options = {"start_cell": np.array(ep.plan.start_cell), "goal_cell": np.array(ep.plan.goal_cell),
               "start_heading_deg": float(ep.plan.heading_deg)}
    return EpisodeBuffer(id=index, seed=ep.plan.seed, options=options, observations=obs,
                         actions=a.astype(np.float32), rewards=rewards, terminations=terminations,
                         truncations=truncations, infos=infos)


def ant_episode_metadata(ep: AntEpisode, map_name: str, cut_margin: int) -> dict:
    """Flat episode attributes: map, attempt, outcome, steps simulated and kept, the cell path."""
    kept = len(ep.clean(cut_margin)[1])
    return {"map_name": map_name, "attempt": int(ep.plan.attempt), "outcome": ep.outcome,
            "cut": bool(ep.outcome in ("collision", "flip")), "simulated_steps": int(ep.steps),
            "kept_steps": int(kept), "replans": int(ep.replans),
            "path_cells": np.asarray(ep.plan.path_cells), "goal_xy": np.asarray(ep.goal, dtype=np.float64),
            "start_heading_deg": float(ep.plan.heading_deg), "phase0": float(ep.plan.phase0)}


@dataclass
class AntDatasetStats:
    """Per-episode and per-step arrays of an ant dataset (per-step ones float32)."""

    lengths: np.ndarray     # [E] kept steps per episode
    outcomes: list          # [E] "success", "collision" / "flip" (cut) or "timeout"
    speed: np.ndarray       # per state row after the first: planar torso speed [m/s]
    z: np.ndarray           # torso height [m]
    up: np.ndarray          # world-z of the torso's up axis
    xy: np.ndarray          # [N, 2]
    actions: np.ndarray     # [N, 8]

    @classmethod
    def from_episodes(cls, episodes) -> AntDatasetStats:
        """Collect from ``(states[T+1, 29], actions[T, 8], outcome)`` triples."""
        L, out, v, z, up, xy, act = [], [], [], [], [], [], []
        for states, actions, outcome in episodes:
            s = np.asarray(states, dtype=np.float64)
            L.append(len(actions))
            out.append(outcome)
            v.append(np.hypot(s[1:, NQ], s[1:, NQ + 1]).astype(np.float32))
            z.append(s[:, 2].astype(np.float32))
            up.append(AntRobot.up_z(s).astype(np.float32))
            xy.append(s[:, :2].astype(np.float32))
            act.append(np.asarray(actions, dtype=np.float32))
        if not L:
            raise ValueError("no episodes")
        return cls(np.asarray(L), out, np.concatenate(v), np.concatenate(z), np.concatenate(up),
                   np.concatenate(xy), np.concatenate(act))

    @property
    def steps(self) -> int:
        return int(self.lengths.sum())

    def summary(self, title: str = "dataset", report: dict | None = None) -> str:
        """A plain-text report; ``report`` is the generator's :meth:`AntReport.as_dict`."""
        L = self.lengths
        n = len(L)
        c = Counter(self.outcomes)
        windows = np.maximum(L - CHUNK + 1, 0)
        sat = np.abs(self.actions) >= 1.0 - 1e-6
        lines = [
            title,
            f"episodes {n}, steps {self.steps:,} ({self.steps * DT / 60:.1f} min of walking at "
            f"{1 / DT:.0f} Hz)",
            f"  reached the goal {c['success']} ({100 * c['success'] / n:.1f} %), cut before a wall "
            f"{c['collision']}, cut before a flip {c['flip']}, timed out {c['timeout']}",
            f"episode length [steps]: {_pct(L, '.0f')}; mean {L.mean():.1f}; {CHUNK}-action "
            f"windows: {windows.sum():,}",
            _block("planar torso speed [m/s]", self.speed, np.arange(0.0, 4.01, 0.5)),
            _block("torso height z [m]", self.z, np.arange(0.2, 1.21, 0.1)),
            f"torso up-axis z: {_pct(self.up, '.3f')}",
            f"actions: mean {self.actions.mean():.3f}, std {self.actions.std():.3f}; at the limit +-1: "
            f"{100 * sat.mean():.1f} % (per actuator: "
            + ", ".join(f"{100 * v:.0f}" for v in sat.mean(axis=0)) + " %)",
        ]
        if report:
            lines += ["", f"generator: {report['attempts']} episodes simulated, {report['kept']} kept "
                      f"({report['cut']} of them cut), {report['steps']:,} kept steps",
                      f"  expert success {100 * report['success_rate']:.1f} %, flip "
                      f"{100 * report['flip_rate']:.1f} %, wall collision "
                      f"{100 * report['collision_rate']:.1f} %, timeout {100 * report['timeout_rate']:.1f} %",
                      f"  speed: mean torso {report['mean_planar_speed']:.2f} m/s, along the cell path "
                      f"{report['mean_path_speed']:.2f} m/s (successes); "
                      f"{report['mean_success_steps']:.0f} steps to the goal on average",
                      "  dropped: " + (", ".join(f"{k} {v}" for k, v in sorted(report["dropped"].items()))
                                       or "none")]
            if "wall_time_s" in report:
                lines.append(f"  wall time {report['wall_time_s']:.1f} s "
                             f"({report['steps'] / max(report['wall_time_s'], 1e-9):,.0f} kept steps/s, "
                             f"writing included)")
        return "\n".join(lines) + "\n"

    def plot(self, path: str | Path, maze: Maze, title: str = "dataset") -> Path:
        """Save a 2 x 3 figure (lengths, speed, height, actions, up axis, coverage) as PNG."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        path = Path(path)
        fig, axs = plt.subplots(2, 3, figsize=(15, 8))
        axs[0, 0].hist(self.lengths, bins=40, color="tab:blue")
        axs[0, 0].set(title="episode length", xlabel="steps", ylabel="episodes")
        axs[0, 1].hist(self.speed, bins=np.linspace(0, 4, 41), color="tab:blue")
        axs[0, 1].set(title="planar torso speed [m/s]", ylabel="steps")
        axs[0, 2].hist(self.z, bins=np.linspace(0.2, 1.2, 41), color="tab:blue")
        axs[0, 2].set(title="torso height [m]", ylabel="steps")
        axs[1, 0].hist(self.actions.ravel(), bins=np.linspace(-1, 1, 41), color="tab:green")
        axs[1, 0].set(title="actions (all actuators)", ylabel="values")
        axs[1, 1].hist(self.up, bins=np.linspace(0, 1, 41), color="tab:orange")
        axs[1, 1].set(title="torso up-axis z", ylabel="steps")
        for ax in axs.flat[1:5]:
            ax.set_yscale("log")
        ax = axs[1, 2]
        xmin, xmax, ymin, ymax = maze.bounds
        h, w = maze.shape
        k = 4
        H, _, _ = np.histogram2d(self.xy[:, 1], self.xy[:, 0], bins=(h * k, w * k),
                                 range=((ymin, ymax), (xmin, xmax)))
        H = np.where(np.kron(maze.grid, np.ones((k, k)))[::-1] > 0, np.nan, H)
        im = ax.imshow(np.log10(1 + H), origin="lower", extent=(xmin, xmax, ymin, ymax), cmap="viridis")
        ax.imshow(np.ma.masked_equal(maze.grid, 0), cmap="gray_r", vmin=0, vmax=1,
                  extent=(xmin, xmax, ymin, ymax), alpha=0.9)
        fig.colorbar(im, ax=ax, label="log10(1 + steps)")
        ax.set(title="where the data lies")
        fig.suptitle(f"{title}: {len(self.lengths)} episodes, {self.steps:,} steps")
        fig.tight_layout()
        fig.savefig(path, dpi=80)
        plt.close(fig)
        return path

    def write(self, out_dir: str | Path, maze: Maze, title: str, report: dict | None = None
              ) -> tuple[Path, Path]:
        """Write ``stats.txt`` and ``stats.png`` into ``out_dir``; returns both paths."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        txt = out / "stats.txt"
        txt.write_text(self.summary(title, report))
        return txt, self.plot(out / "stats.png", maze, title)


def generate_ant_dataset(episodes: int, seed: int = 0, dataset_id: str | None = None,
                         force: bool = False, noise: float = 0.2, map_name: str = TRAIN_MAP,
                         max_steps: int = ANT_MAX_STEPS, batch_size: int = 64,
                         stats_dir: str | Path | None = None, progress: bool = False,
                         params: GaitParams | None = None,
                         config: AntExpertConfig | None = None) -> tuple[Path, str]:
    """Simulate expert episodes and write them as a Minari dataset (all or nothing).

    Args:
        episodes: episodes to write (successes, timeouts and the clean parts of cut episodes).
        seed: master seed; the same seed gives the same dataset for any ``batch_size``.
        dataset_id: Minari id; default :func:`default_ant_dataset_id` of the map.
        force: replace an existing dataset with this id.
        noise: action noise std (0.2 as D4RL/Minari; overrides ``config.action_noise``).
        map_name: built-in map name or CSV path (the training maze by default).
        max_steps: steps before an episode is cut as a timeout (the env's limit by default).
        batch_size: episodes simulated in lock-step.
        stats_dir: also write ``stats.txt`` / ``stats.png`` here.
        progress: show a progress bar.
        params, config: gait (default: the shipped tuned file) and the rest.

    Returns:
        The dataset's folder and the statistics text (also in ``<folder>/stats/stats.txt``).

    Raises:
        DatasetError: a bad id; DatasetExistsError: it exists and ``force`` is False;
        ValueError: bad arguments or map; RuntimeError: too many dropped episodes.
    """
    from . import dataset as ds

    if max_steps > ANT_MAX_STEPS:
        raise ValueError(f"max_steps {max_steps} exceeds the env's time limit of {ANT_MAX_STEPS} steps")
    maze = Maze.load(map_name, cell_size=ANT.cell_size, name=Path(map_name).stem)
    if Path(map_name).suffix:
        map_name = str(Path(map_name).resolve())
    dataset_id = dataset_id or default_ant_dataset_id(map_name)
    ds.validate_dataset_id(dataset_id)
    final = ds.datasets_root() / dataset_id
    if final.exists() and not force:
        raise ds.DatasetExistsError(f"dataset {dataset_id!r} already exists at {final}; "
                                    f"pass --force (force=True) to overwrite it")
    params = params or GaitParams.load()
    config = replace(config or AntExpertConfig(), action_noise=float(noise))
    report = AntReport()
    collected: list = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, unit="ep", dynamic_ncols=True, desc="ant expert")
    t0 = time.perf_counter()

    def batches():
        index = 0
        for batch in generate(maze, episodes, seed, params, config, max_steps, batch_size, report=report):
            out = []
            for ep in batch:
                s, a = ep.clean(config.cut_margin)
                collected.append((s, a, ep.outcome))
                out.append((ant_episode_buffer(ep, maze, index, config.cut_margin),
                            ant_episode_metadata(ep, map_name, config.cut_margin)))
                index += 1
            if bar is not None:
                bar.update(len(out))
                bar.set_postfix(success=f"{report.rate('success'):.2f}", flip=f"{report.rate('flip'):.2f}",
                                refresh=False)
            yield out

    holder: dict = {}

    def extra() -> dict:
        holder["report"] = {**report.as_dict(), "wall_time_s": time.perf_counter() - t0}
        return {"generator": "ditree_envs.experts.ant_expert", "robot": "ant", "map_name": map_name,
                "seed": seed, "episodes": episodes, "max_steps": max_steps, "batch_size": batch_size,
                "config": asdict(config), "params": asdict(params), "report": holder["report"]}

    def finalize(folder: Path) -> None:
        holder["stats"] = AntDatasetStats.from_episodes(collected)
        holder["stats"].write(folder / "stats", maze, dataset_id, holder["report"])

    try:
        path = ds.write_dataset(
            dataset_id, batches(), ant_env_spec(map_name), force=force,
            algorithm_name="ditree ant expert: cell-path waypoints + CPG trot with PD",
            description=(f"{episodes} expert AntMaze episodes on {map_name}, seed {seed}, action noise "
                         f"{noise}: BFS cell path with noisy waypoints, a CPG trot gait with joint PD "
                         "steered in the torso's yaw frame (ditree_envs/experts/ant_expert.py); "
                         "episodes end within "
                         f"{config.success_radius} m of the goal or are cut {config.cut_margin} steps "
                         "before a wall contact or a flip."),
            extra_metadata=extra, finalize=finalize)
    finally:
        if bar is not None:
            bar.close()
    rep = {**holder["report"], "wall_time_s": time.perf_counter() - t0}
    text = holder["stats"].summary(dataset_id, rep)
    (path / "stats" / "stats.txt").write_text(text)
    if stats_dir is not None:
        holder["stats"].write(stats_dir, maze, dataset_id, rep)
    return path, text


def _pct(x: np.ndarray, fmt: str) -> str:
    p = np.percentile(x, [0, 5, 50, 95, 100])
    return ", ".join(f"{name} {format(v, fmt)}" for name, v in zip(("min", "p5", "median", "p95", "max"), p))


def _block(name: str, x: np.ndarray, edges: np.ndarray) -> str:
    """A text histogram: one line per bin with a bar and the share of samples."""
    x = np.asarray(x, dtype=np.float64)
    counts, _ = np.histogram(np.clip(x, edges[0], edges[-1]), bins=edges)
    share = counts / max(len(x), 1)
    rows = [f"{name}: mean {x.mean():.3f}, std {x.std():.3f}, {_pct(x, '.3f')}"]
    for lo, hi, s in zip(edges[:-1], edges[1:], share):
        rows.append(f"  [{lo:5.2f}, {hi:5.2f})  {'#' * int(round(40 * s)):<40s} {100 * s:5.1f} %")
    return "\n".join(rows)
