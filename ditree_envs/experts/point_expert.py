"""The batched point-mass expert: grid path -> smooth reference -> velocity tracking -> the ball.

One episode is planned like the car expert's (:mod:`ditree_envs.experts.car_expert`, whose path
and reference code it reuses):

1. **Start and goal.** A random free start cell and a random free goal cell at least
   ``min_path_cells`` grid steps away; the ball starts at rest at the start cell's centre.
2. **Grid path.** Dijkstra on the 4-connected free cells, with the car expert's wall penalty and
   random jitter.
3. **Reference.** The car expert's rounded, sideways-offset polyline through the path's corner
   cells with a curvature speed profile ``min(cruise, sqrt(a_lat / |kappa|))`` made reachable by
   a braking pass.
4. **Tracking.** A carrot ``L0 + tau |v|`` ahead on the reference sets the desired velocity
   ``v* = v_ref * (carrot - p) / |carrot - p|`` (``v_ref`` read a short preview ahead on the
   profile); the force is the damping that holds ``v*`` plus a proportional velocity loop,
   ``u = (b v* + m k_v (v* - v)) / gear``. Ornstein-Uhlenbeck noise is added to both force
   components; actions are clipped to the action box and rounded to float32 (the env's action
   dtype), so the stored actions replay bit for bit.

Episodes run in lock-step with one :func:`ditree_envs.point.robot.propagate` call per step; an
episode ends on reaching the goal disc (success), on a collision or after ``max_steps`` steps
(both dropped), and a success closer than ``min_clearance`` to a wall is dropped too.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from ..maze import MapError, Maze
from ..point.robot import DAMPING, DT, GEAR, MASS, POINT
from .car_expert import (
    NEAREST_WINDOW,
    REF_DS,
    REF_EXTENSION,
    GenerationReport,
    _near_wall,
    _uniform,
    check_config,
    episode_seed,
    generate_episodes,
    grid_path,
    reference,
)

NOISE_TIME = 0.1  # s, correlation time of the force noise
SPEED_PREVIEW = 0.1  # s, the speed set-point is read this far ahead on the profile


@dataclass(frozen=True)
class PointExpertConfig:
    """Ranges of the per-episode parameters (each drawn uniformly from its ``(low, high)``)."""

    cruise_speed: tuple[float, float] = (1.5, 4.5)     # m/s on straights (5 m/s per axis at most)
    lateral_accel: tuple[float, float] = (4.0, 15.0)   # m/s^2; turn speed sqrt(a / kappa)
    brake_accel: tuple[float, float] = (4.0, 12.0)     # m/s^2 planned deceleration (23.9 at full force)
    corner_radius: tuple[float, float] = (0.3, 0.5)    # m, arcs replacing grid corners
    max_offset: float = 0.15                           # m, bound on |lateral offset|
    offset_wavelength: tuple[float, float] = (2.0, 6.0)  # m, period of the offset wave
    lookahead: tuple[float, float] = (0.2, 0.4)        # m, carrot distance L0
    lookahead_time: tuple[float, float] = (0.05, 0.15)  # s, carrot growth with speed (tau)
    speed_gain: tuple[float, float] = (6.0, 15.0)      # 1/s, velocity loop k_v
    noise_force: tuple[float, float] = (0.0, 0.3)      # OU std added to each force component
    min_path_cells: int = 3                            # grid steps between start and goal
    min_clearance: float = 0.03                        # m; closer episodes are dropped
    wall_penalty: float = 0.5                          # extra cost of cells next to a wall
    path_jitter: float = 0.05                          # random cell-cost jitter (tie breaking)

    def __post_init__(self) -> None:
        check_config(self)


@dataclass
class PointPlan:
    """Everything drawn for one episode before it is simulated."""

    attempt: int
    seed: int
    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    start_xy: np.ndarray
    goal_xy: np.ndarray
    path_cells: np.ndarray       # [K, 2] grid path, start to goal
    ref_xy: np.ndarray           # [L, 2] reference, REF_DS apart
    ref_v: np.ndarray            # [L] speed profile
    noise: np.ndarray            # [max_steps, 2] force noise
    params: dict

    @property
    def start_state(self) -> np.ndarray:
        return POINT.start_state(self.start_xy)


@dataclass
class PointEpisode:
    """A simulated episode: ``states[T+1, 4]`` (row 0 the start) and ``actions[T, 2]``."""

    plan: PointPlan
    states: np.ndarray
    actions: np.ndarray
    goal: np.ndarray
    status: str                  # "success", "collision", "timeout" or "clearance"
    min_clearance: float

    @property
    def steps(self) -> int:
        return len(self.actions)


def _ou_noise(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    a = np.exp(-DT / NOISE_TIME)
    xi = rng.standard_normal((n, 2)) * np.sqrt(1.0 - a * a)
    return lfilter([1.0], [1.0, -a], xi, axis=0) * sigma


def plan_episode(maze: Maze, config: PointExpertConfig, master_seed: int, attempt: int,
                 max_steps: int, free: np.ndarray | None = None,
                 near_wall: np.ndarray | None = None) -> PointPlan:
    """Draw start, goal and parameters of one attempt and build its reference."""
    seed = episode_seed(master_seed, attempt)
    rng = np.random.default_rng(seed)
    free = maze.free_cells() if free is None else free
    near_wall = _near_wall(maze) if near_wall is None else near_wall
    for _ in range(1000):
        start = tuple(int(v) for v in free[rng.integers(len(free))])
        d = maze.cell_distances(start)[free[:, 0], free[:, 1]]
        ok = free[(d >= config.min_path_cells) & np.isfinite(d)]
        if len(ok):
            goal = tuple(int(v) for v in ok[rng.integers(len(ok))])
            break
    else:
        raise MapError(f"map {maze.name!r} has no two connected free cells {config.min_path_cells} or "
                       f"more grid steps apart (the point expert's min_path_cells); use a larger map")
    cost = 1.0 + config.wall_penalty * near_wall + config.path_jitter * rng.random(maze.shape)
    path = grid_path(maze, start, goal, cost)
    o_amp_total = _uniform(rng, (0.0, config.max_offset))
    o_share = float(rng.uniform())
    p = {
        "cruise_speed": _uniform(rng, config.cruise_speed),
        "lateral_accel": _uniform(rng, config.lateral_accel),
        "brake_accel": _uniform(rng, config.brake_accel),
        "corner_radius": _uniform(rng, config.corner_radius),
        "offset_mean": float(rng.choice([-1.0, 1.0])) * o_amp_total * o_share,
        "offset_amplitude": o_amp_total * (1.0 - o_share),
        "offset_wavelength": _uniform(rng, config.offset_wavelength),
        "offset_phase": _uniform(rng, (0.0, 2 * np.pi)),
        "lookahead": _uniform(rng, config.lookahead),
        "lookahead_time": _uniform(rng, config.lookahead_time),
        "speed_gain": _uniform(rng, config.speed_gain),
        "noise_force": _uniform(rng, config.noise_force),
    }
    ref_xy, ref_v = reference(maze, path, p)
    noise = _ou_noise(rng, max_steps, p["noise_force"])
    p["path_length_m"] = float(len(ref_xy) * REF_DS - REF_EXTENSION)
    return PointPlan(attempt, seed, start, goal, maze.cell_to_world(start), maze.cell_to_world(goal),
                     path, ref_xy, ref_v, noise, p)


def _controller_step(state, rows, ref_xy, ref_v, ref_len, idx, prm, noise):
    """Actions ``[n, 2]`` (float32-representable) for the active episodes ``rows``."""
    n = len(state)
    p, v = state[:, :2], state[:, 2:4]
    last = ref_len[rows] - 1
    win = np.minimum(idx[:, None] + np.arange(NEAREST_WINDOW), last[:, None])
    pts = ref_xy[rows[:, None], win]
    d2 = ((pts - p[:, None]) ** 2).sum(axis=-1)
    idx = win[np.arange(n), np.argmin(d2, axis=1)]
    speed = np.hypot(v[:, 0], v[:, 1])
    look = prm["lookahead"] + prm["lookahead_time"] * speed
    j = np.minimum(idx + np.ceil(look / REF_DS).astype(np.int64), last)
    to = ref_xy[rows, j] - p
    dirn = to / np.maximum(np.hypot(to[:, 0], to[:, 1]), 1e-6)[:, None]
    jp = np.minimum(idx + np.ceil(speed * SPEED_PREVIEW / REF_DS).astype(np.int64), last)
    v_des = ref_v[rows, jp][:, None] * dirn
    u = (DAMPING * v_des + MASS * prm["speed_gain"][:, None] * (v_des - v)) / GEAR + noise
    u = np.clip(u, POINT.action_low, POINT.action_high).astype(np.float32).astype(np.float64)
    return u, idx


def rollout(maze: Maze, plans: list[PointPlan], max_steps: int, min_clearance: float = 0.0,
            on_finish: Callable[[int, str], None] | None = None) -> list[PointEpisode]:
    """Simulate ``plans`` in lock-step (see the module docstring); one episode per plan."""
    B = len(plans)
    if B == 0:
        return []
    lengths = np.array([len(p.ref_xy) for p in plans])
    L = int(lengths.max())
    ref_xy = np.empty((B, L, 2))
    ref_v = np.empty((B, L))
    for b, p in enumerate(plans):
        n = len(p.ref_xy)
        ref_xy[b, :n], ref_xy[b, n:] = p.ref_xy, p.ref_xy[-1]
        ref_v[b, :n], ref_v[b, n:] = p.ref_v, p.ref_v[-1]
    prm_all = {k: np.array([p.params[k] for p in plans])
               for k in ("lookahead", "lookahead_time", "speed_gain")}
    noise_all = np.stack([p.noise[:max_steps] for p in plans])
    goals = np.stack([p.goal_xy for p in plans])
    states = np.empty((B, max_steps + 1, 4))
    actions = np.empty((B, max_steps, 2), dtype=np.float32)
    states[:, 0] = np.stack([p.start_state for p in plans])
    status = np.array(["timeout"] * B, dtype=object)
    steps = np.full(B, max_steps)
    clear = np.zeros(B)
    active = np.arange(B)
    cur = states[:, 0].copy()
    idx = np.zeros(B, dtype=np.int64)
    for t in range(max_steps):
        prm = {k: v[active] for k, v in prm_all.items()}
        u, idx = _controller_step(cur, active, ref_xy, ref_v, lengths, idx, prm, noise_all[active, t])
        nxt = POINT.propagate(cur, u[:, None])[:, 1]
        states[active, t + 1] = nxt
        actions[active, t] = u
        hit = POINT.in_collision(maze, nxt)
        reached = ~hit & (np.hypot(nxt[:, 0] - goals[active, 0], nxt[:, 1] - goals[active, 1])
                          < POINT.goal_tolerance)
        done = hit | reached
        if done.any():
            for b, h in zip(active[done], hit[done]):
                steps[b] = t + 1
                status[b] = "collision"
                if not h:
                    clear[b] = float(POINT.clearance(maze, states[b, :t + 2]).min())
                    status[b] = "success" if clear[b] >= min_clearance else "clearance"
                if on_finish is not None:
                    on_finish(int(b), status[b])
            keep = ~done
            active, cur, idx = active[keep], nxt[keep], idx[keep]
        else:
            cur = nxt
        if active.size == 0:
            break
    if on_finish is not None:
        for b in active:
            on_finish(int(b), "timeout")
    return [PointEpisode(p, states[b, :steps[b] + 1].copy(), actions[b, :steps[b]].copy(), goals[b],
                         str(status[b]), float(clear[b])) for b, p in enumerate(plans)]


def generate(maze: Maze, n_episodes: int, seed: int, config: PointExpertConfig | None = None,
             max_steps: int = 3000, batch_size: int = 512, max_attempts: int | None = None,
             report: GenerationReport | None = None,
             progress: Callable[[str], None] | None = None) -> Iterator[list[PointEpisode]]:
    """Yield batches of successful episodes until ``n_episodes`` have been kept; attempt ``k``
    draws everything from :func:`episode_seed` ``(seed, k)``, so a seed gives the same episodes
    for any batch size (as the car expert's :func:`~ditree_envs.experts.car_expert.generate`)."""
    yield from generate_episodes(maze, n_episodes, seed, plan_episode, rollout, config or PointExpertConfig(),
                                 max_steps, batch_size, max_attempts, report, progress)
