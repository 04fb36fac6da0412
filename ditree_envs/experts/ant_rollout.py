"""The ant expert's episodes: waypoints along a cell path, the follower, and lock-step rollouts.

:func:`plan_episode` draws an episode, :func:`rollout` simulates a batch of them with the gait of
:mod:`ditree_envs.experts.ant_gait` on one private MuJoCo data each, and :func:`generate` /
:func:`evaluate` keep or count the results (:mod:`ditree_envs.experts.ant_expert`'s docstring
has the scheme).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..ant.robot import ANT, DT, FRAME_SKIP, NQ, STATE_DIM, AntRobot
from ..maze import Maze
from .ant_gait import CPGController, GaitParams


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
    """Waypoints with memory for a batch of episodes (Minari's scheme; :mod:`ditree_envs.experts.ant_expert`).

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

    def merge(self, other: AntReport) -> None:
        """Add another run's counts (one map's, when a dataset spans several maps)."""
        self.attempts += other.attempts
        self.outcomes.update(other.outcomes)
        self.kept += other.kept
        self.steps += other.steps
        self.dropped.update(other.dropped)
        self.cut += other.cut
        self.sim_steps += other.sim_steps
        self.planar_speed_sum += other.planar_speed_sum
        self.path_speed += other.path_speed
        self.success_steps += other.success_steps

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
