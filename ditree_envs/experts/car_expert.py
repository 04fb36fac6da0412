"""The batched car expert: grid path -> smooth reference -> pure pursuit -> the project's dynamics.

One episode is planned in four steps (all per episode, cheap):

1. **Start and goal.** A random free start cell and a random free goal cell at least
   ``min_path_cells`` grid steps away; the car starts at rest at the start cell's centre. Its
   heading is, with probability ``aligned_start_prob``, the direction of the first path segment
   plus Gaussian noise, and otherwise uniform in [0, 360) deg (the car then has to turn from rest
   on its tightest circle, r = 0.16 m, which fits a 1 m corridor).
2. **Grid path.** Dijkstra on the 4-connected free cells. Entering a cell costs 1, plus
   ``wall_penalty`` when one of its 8 neighbours is a wall, plus a small random jitter that breaks
   ties between equally short routes differently per episode. Cell centres are the medial axis of
   1-cell corridors, so the path keeps the largest clearance there; in open areas the penalty
   keeps it off walls.
3. **Reference.** The polyline through the path's corner cells, with every corner replaced by a
   circular arc of radius ``corner_radius`` (the arc stays >= 0.5 m from every wall of the
   corner cell for radius <= 0.5 m), shifted sideways by a slowly varying offset
   ``o(s) = o0 + A sin(2 pi s / lambda + phi)`` with ``|o0| + A <= max_offset`` (faded in over
   the first 0.6 m), resampled every ``REF_DS`` metres. A speed profile
   ``min(cruise, sqrt(a_lat / |kappa|))`` is made reachable with a backward braking pass.
4. **Tracking.** Pure pursuit on the course angle ``psi + C1 delta`` with a lookahead
   ``L0 + tau v`` gives a steering angle set-point; the speed set-point comes from the profile a
   short preview ahead, slowed to a crawl while the target lies more than 60 deg off the
   course (and held at zero until the wheels are turned). Because the actions are the *rates*
   of D and delta, inner P loops turn the set-points into ``u_delta = k_delta (delta* - delta)``
   and ``u_D = k_D (D* - D)``, with ``D* = D_ss(v*) + k_v (v* - v)`` (``D_ss`` the throttle that
   holds speed ``v*``). Ornstein-Uhlenbeck noise is added to both rates; actions are clipped to
   the action box and rounded to float32, the dtype of the env's action space, so the stored
   actions replay bit-for-bit.

Many episodes run in lock-step: each step computes the actions of all active episodes with
numpy and calls :func:`ditree_envs.car.dynamics.propagate` once, then checks every new state with
the project's collision test (:meth:`CarRobot.in_collision`). An episode ends on reaching the goal
disc (success), on a collision or after ``max_steps`` steps (both dropped, with the reason); a
successful episode whose footprint came closer than ``min_clearance`` to a wall is dropped too
("clearance"), so the data keeps a safety margin.
"""

from __future__ import annotations

import heapq
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.signal import lfilter

from ..car import dynamics
from ..car.robot import CAR
from ..maze import MapError, Maze
from ..problem import arc_length

REF_DS = 0.02            # m between reference samples
REF_EXTENSION = 1.5      # m of straight reference beyond the goal, so the lookahead is defined
NEAREST_WINDOW = 48      # reference samples searched ahead of the last nearest point per step
KAPPA_MAX = dynamics.C2 * dynamics.DELTA_LIMITS[1]  # tightest path curvature, 1/0.16 m
TURN_SPEED = 0.4         # m/s while turning towards a target more than 60 deg off the course
START_TURN_DEG = 45.0    # a start heading this far off the path begins with a full-lock turn
TURN_EXIT_DEG = 25.0     # the start turn ends when the target is this close to the course
K_D = 25.0               # 1/s, inner loop D* -> u_D
SPEED_PREVIEW = 0.15     # s, the speed set-point is read this far ahead on the profile
NOISE_TIME = 0.2         # s, correlation time of the action noise


@dataclass(frozen=True)
class CarExpertConfig:
    """Ranges of the per-episode parameters (each drawn uniformly from its ``(low, high)``).

    The defaults were chosen so that nearly every episode succeeds on the training maze while
    speeds, lines through turns and action noise vary widely; see docs/dataset.md.
    """

    cruise_speed: tuple[float, float] = (1.0, 3.6)     # m/s on straights (3.72 m/s at D = 1)
    lateral_accel: tuple[float, float] = (2.0, 10.0)   # m/s^2; turn speed sqrt(a / kappa)
    brake_accel: tuple[float, float] = (2.5, 5.0)      # m/s^2 planned deceleration before turns
    corner_radius: tuple[float, float] = (0.3, 0.5)    # m, arcs replacing grid corners
    max_offset: float = 0.12                           # m, bound on |lateral offset|
    offset_wavelength: tuple[float, float] = (2.0, 6.0)  # m, period of the offset wave
    lookahead: tuple[float, float] = (0.25, 0.45)      # m, pure-pursuit base lookahead L0
    lookahead_time: tuple[float, float] = (0.05, 0.15)  # s, lookahead growth with speed (tau)
    steer_gain: tuple[float, float] = (10.0, 25.0)     # 1/s, k_delta
    speed_gain: tuple[float, float] = (0.5, 1.5)       # k_v, throttle per m/s of speed error
    noise_steer: tuple[float, float] = (0.0, 0.5)      # rad/s, OU std added to u_delta
    noise_throttle: tuple[float, float] = (0.0, 2.0)   # 1/s, OU std added to u_D
    aligned_start_prob: float = 0.7                    # else the start heading is uniform
    heading_noise_deg: float = 20.0                    # std around the first path direction
    min_path_cells: int = 3                            # grid steps between start and goal
    min_clearance: float = 0.03                        # m; closer episodes are dropped
    wall_penalty: float = 0.5                          # extra cost of cells next to a wall
    path_jitter: float = 0.05                          # random cell-cost jitter (tie breaking)

    def __post_init__(self) -> None:
        check_config(self)


def check_config(config) -> None:
    """ValueError unless an expert config's ranges are ordered and its reference fits the cells
    (``corner_radius``, ``max_offset``, ``min_path_cells``, ``min_clearance``; every expert that
    builds :func:`reference` has them)."""
    for name, value in asdict(config).items():
        if isinstance(value, tuple) and not value[0] <= value[1]:
            raise ValueError(f"{name}: low {value[0]} > high {value[1]}")
    if not 0.0 <= config.max_offset < config.corner_radius[0]:
        raise ValueError("max_offset must be in [0, corner_radius low): the offset arc would fold")
    if config.corner_radius[1] > 0.5:
        raise ValueError("corner_radius above 0.5 m leaves the corner cell")
    if config.min_path_cells < 1:
        raise ValueError("min_path_cells must be >= 1")
    if config.min_clearance < 0.0:
        raise ValueError("min_clearance must be >= 0")


@dataclass
class EpisodePlan:
    """Everything drawn for one episode before it is simulated."""

    attempt: int                 # index of the attempt in the generator's sequence
    seed: int                    # the episode's own RNG seed (from the master seed and attempt)
    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    start_xy: np.ndarray         # world (x, y) of the start cell centre
    goal_xy: np.ndarray          # world (x, y) of the goal cell centre
    heading_deg: float
    aligned_start: bool
    path_cells: np.ndarray       # [K, 2] grid path, start to goal
    ref_xy: np.ndarray           # [L, 2] reference, REF_DS apart
    ref_v: np.ndarray            # [L] speed profile
    noise: np.ndarray            # [max_steps, 2] action noise (u_D, u_delta)
    params: dict                 # the drawn scalar parameters

    @property
    def start_state(self) -> np.ndarray:
        """The car at rest at the start cell centre, facing ``heading_deg``."""
        return CAR.start_state(self.start_xy, self.heading_deg)


@dataclass
class CarEpisode:
    """A simulated episode: ``states[T+1, 6]`` (row 0 the start) and ``actions[T, 2]``."""

    plan: EpisodePlan
    states: np.ndarray
    actions: np.ndarray
    goal: np.ndarray             # world (x, y) of the goal cell centre
    status: str                  # "success", "collision", "timeout" or "clearance"
    min_clearance: float         # smallest footprint clearance to the walls over the states [m]

    @property
    def steps(self) -> int:
        return len(self.actions)


@dataclass
class GenerationReport:
    """Counts of a generator run: attempts, kept episodes and drops by reason."""

    attempts: int = 0
    kept: int = 0
    steps: int = 0
    dropped: Counter = field(default_factory=Counter)   # reason -> count
    dropped_by_start: Counter = field(default_factory=Counter)  # "reason/aligned|random" -> count

    def as_dict(self) -> dict:
        return {"attempts": self.attempts, "kept": self.kept, "steps": self.steps,
                "dropped": dict(self.dropped), "dropped_by_start": dict(self.dropped_by_start),
                "drop_rate": (self.attempts - self.kept) / self.attempts if self.attempts else 0.0}


# --- planning --------------------------------------------------------------------------------
def _near_wall(maze: Maze) -> np.ndarray:
    """Free cells with a wall among their 8 neighbours."""
    g = maze.grid.astype(bool)
    p = np.pad(g, 1, constant_values=True)
    h, w = g.shape
    near = np.zeros_like(g)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            near |= p[1 + dr:1 + dr + h, 1 + dc:1 + dc + w]
    return near & ~g


def grid_path(maze: Maze, start, goal, cost: np.ndarray) -> np.ndarray:
    """Cheapest 4-connected path from ``start`` to ``goal`` (cells), entering cell c costs cost[c].

    Returns:
        [K, 2] int array of (row, col), start first and goal last.
    """
    h, w = maze.shape
    start, goal = tuple(int(v) for v in start), tuple(int(v) for v in goal)
    dist = np.full((h, w), np.inf)
    prev = np.full((h, w, 2), -1, dtype=np.int64)
    dist[start] = 0.0
    heap = [(0.0, start)]
    free = maze.grid == 0
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if (r, c) == goal:
            break
        if d > dist[r, c]:
            continue
        for nr, nc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if 0 <= nr < h and 0 <= nc < w and free[nr, nc]:
                nd = d + cost[nr, nc]
                if nd < dist[nr, nc]:
                    dist[nr, nc] = nd
                    prev[nr, nc] = (r, c)
                    heapq.heappush(heap, (nd, (nr, nc)))
    if not np.isfinite(dist[goal]):
        raise ValueError(f"goal {goal} is not reachable from {start} on map {maze.name!r}")
    path = [goal]
    while path[-1] != start:
        path.append(tuple(prev[path[-1]]))
    return np.array(path[::-1], dtype=np.int64)


def corner_vertices(path_cells: np.ndarray) -> np.ndarray:
    """The path's first cell, every cell where the direction changes, and the last cell."""
    d = np.diff(path_cells, axis=0)
    turn = np.any(d[1:] != d[:-1], axis=1)
    keep = np.concatenate([[True], turn, [True]])
    return path_cells[keep]


def rounded_polyline(vertices: np.ndarray, radius: float, step: float = REF_DS / 4) -> np.ndarray:
    """Dense points along a polyline whose corners are replaced by arcs of ``radius``.

    The tangent length ``radius * tan(theta / 2)`` is capped at half of each adjacent segment.
    """
    v = np.asarray(vertices, dtype=np.float64)
    pieces = [v[:1]]
    cur = v[0]
    for i in range(1, len(v) - 1):
        a = v[i] - v[i - 1]
        b = v[i + 1] - v[i]
        la, lb = np.linalg.norm(a), np.linalg.norm(b)
        a, b = a / la, b / lb
        cross = a[0] * b[1] - a[1] * b[0]
        theta = np.arccos(np.clip(a @ b, -1.0, 1.0))
        if theta < 1e-9:
            continue
        t = min(radius * np.tan(theta / 2), 0.5 * la, 0.5 * lb)
        r = t / np.tan(theta / 2)
        t1 = v[i] - t * a
        pieces.append(_line(cur, t1, step))
        n = np.array([-a[1], a[0]]) * np.sign(cross)      # towards the arc centre
        centre = t1 + r * n
        phi0 = np.arctan2(*(t1 - centre)[::-1])
        sweep = np.sign(cross) * theta
        k = max(2, int(np.ceil(abs(sweep) * r / step)) + 1)
        phi = phi0 + np.linspace(0.0, sweep, k)
        pieces.append(centre + r * np.column_stack([np.cos(phi), np.sin(phi)]))
        cur = v[i] + t * b
    pieces.append(_line(cur, v[-1], step))
    pts = np.concatenate(pieces)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12])
    return pts[keep]


def _line(p0: np.ndarray, p1: np.ndarray, step: float) -> np.ndarray:
    k = max(2, int(np.ceil(np.linalg.norm(p1 - p0) / step)) + 1)
    return p0 + np.linspace(0.0, 1.0, k)[:, None] * (p1 - p0)


def resample(pts: np.ndarray, ds: float) -> np.ndarray:
    """Points ``ds`` apart in arc length along a dense polyline (last point kept)."""
    s = arc_length(pts)
    q = np.append(np.arange(0.0, s[-1], ds), s[-1])
    return np.column_stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])])


def _tangents(pts: np.ndarray) -> np.ndarray:
    t = np.gradient(pts, axis=0)
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def curvature(pts: np.ndarray, ds: float, smooth: int = 5) -> np.ndarray:
    """Signed curvature of points ``ds`` apart, smoothed over ``smooth`` samples."""
    d1 = np.gradient(pts, ds, axis=0)
    d2 = np.gradient(d1, ds, axis=0)
    k = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(np.linalg.norm(d1, axis=1) ** 3, 1e-12)
    if smooth > 1 and len(k) > smooth:
        k = np.convolve(k, np.ones(smooth) / smooth, mode="same")
    return k


def speed_profile(kappa: np.ndarray, ds: float, cruise: float, a_lat: float, a_brake: float) -> np.ndarray:
    """``min(cruise, sqrt(a_lat/|kappa|))``, lowered so that braking at ``a_brake`` reaches it."""
    v = np.minimum(cruise, np.sqrt(a_lat / np.maximum(np.abs(kappa), 1e-6)))
    s = np.arange(len(v)) * ds
    # v_i^2 <= v_j^2 + 2 a (s_j - s_i) for every j >= i: a reverse running minimum.
    e = (v ** 2 + 2.0 * a_brake * s)[::-1]
    return np.sqrt(np.maximum(np.minimum.accumulate(e)[::-1] - 2.0 * a_brake * s, 0.0))


def reference(maze: Maze, path_cells: np.ndarray, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """The smoothed, offset reference ``[L, 2]`` and its speed profile ``[L]`` for one episode."""
    base = rounded_polyline(maze.cell_to_world(corner_vertices(path_cells)), p["corner_radius"])
    base = resample(base, REF_DS)
    s = np.arange(len(base)) * REF_DS
    fade = np.clip(s / 0.6, 0.0, 1.0)
    fade = fade * fade * (3.0 - 2.0 * fade)
    off = fade * (p["offset_mean"] + p["offset_amplitude"]
                  * np.sin(2 * np.pi * s / p["offset_wavelength"] + p["offset_phase"]))
    t = _tangents(base)
    pts = base + off[:, None] * np.column_stack([-t[:, 1], t[:, 0]])
    pts = resample(pts, REF_DS)
    tail = _tangents(pts)[-1]
    ext = pts[-1] + np.arange(1, int(REF_EXTENSION / REF_DS) + 1)[:, None] * REF_DS * tail
    pts = np.concatenate([pts, ext])
    kap = curvature(pts, REF_DS)
    v = speed_profile(kap, REF_DS, p["cruise_speed"], p["lateral_accel"], p["brake_accel"])
    return pts, v


def start_turn_direction(maze: Maze, xy: np.ndarray, heading_deg: float, path_deg: float) -> int:
    """0 when the start heading is within START_TURN_DEG of the path, else the side (+1 left,
    -1 right) whose full-lock turning circle from rest keeps more clearance to the walls.

    At rest the wheels turn first, then the car drives a circle of radius 1/KAPPA_MAX tangent to
    its course ``psi + C1 delta``; both candidate circles are swept over the needed turn.
    """
    err = float(dynamics.wrap_angle(np.radians(path_deg - heading_deg)))
    if abs(err) <= np.radians(START_TURN_DEG):
        return 0
    psi0 = np.radians(heading_deg)
    r = 1.0 / KAPPA_MAX
    best, best_clear = 1, -np.inf
    for sign in (1, -1):
        need = (err if sign > 0 else -err) % (2 * np.pi)
        theta = np.linspace(0.0, need, 60)
        chi0 = psi0 + sign * dynamics.C1 * dynamics.DELTA_LIMITS[1]
        c = xy + sign * r * np.array([-np.sin(chi0), np.cos(chi0)])
        pos = c + sign * r * np.column_stack([np.sin(chi0 + sign * theta), -np.cos(chi0 + sign * theta)])
        poses = np.column_stack([pos, psi0 + sign * theta, np.zeros((len(theta), 3))])
        clear = float(CAR.clearance(maze, poses).min())
        if clear > best_clear:
            best, best_clear = sign, clear
    return best


def _uniform(rng: np.random.Generator, lohi: tuple[float, float]) -> float:
    return float(rng.uniform(lohi[0], lohi[1]))


def _ou_noise(rng: np.random.Generator, n: int, sigma: np.ndarray) -> np.ndarray:
    """Ornstein-Uhlenbeck noise ``[n, len(sigma)]`` with stationary std ``sigma``, from zero."""
    a = np.exp(-dynamics.DT / NOISE_TIME)
    xi = rng.standard_normal((n, len(sigma))) * np.sqrt(1.0 - a * a)
    return lfilter([1.0], [1.0, -a], xi, axis=0) * sigma


def episode_seed(master_seed: int, attempt: int) -> int:
    """The RNG seed of one attempt, derived from the master seed (stable across batch sizes)."""
    return int(np.random.SeedSequence([int(master_seed), int(attempt)]).generate_state(1)[0])


def plan_episode(maze: Maze, config: CarExpertConfig, master_seed: int, attempt: int,
                 max_steps: int, free: np.ndarray | None = None,
                 near_wall: np.ndarray | None = None) -> EpisodePlan:
    """Draw start, goal, heading and parameters of one attempt and build its reference."""
    seed = episode_seed(master_seed, attempt)
    rng = np.random.default_rng(seed)
    free = maze.free_cells() if free is None else free
    near_wall = _near_wall(maze) if near_wall is None else near_wall
    for _ in range(1000):
        start = tuple(int(v) for v in free[rng.integers(len(free))])
        d = maze.cell_distances(start)
        ok = free[(d[free[:, 0], free[:, 1]] >= config.min_path_cells)
                  & np.isfinite(d[free[:, 0], free[:, 1]])]
        if len(ok):
            goal = tuple(int(v) for v in ok[rng.integers(len(ok))])
            break
    else:
        raise MapError(f"map {maze.name!r} has no two connected free cells {config.min_path_cells} or "
                       f"more grid steps apart (the car expert's min_path_cells): an episode needs a "
                       f"start and a goal that far apart; use a larger map")
    cost = 1.0 + config.wall_penalty * near_wall + config.path_jitter * rng.random(maze.shape)
    path = grid_path(maze, start, goal, cost)
    first = path[1] - path[0]
    first_deg = float(np.degrees(np.arctan2(-first[0], first[1])))  # row up = +y
    aligned = bool(rng.random() < config.aligned_start_prob)
    if aligned:
        heading = first_deg + float(rng.normal(0.0, config.heading_noise_deg))
    else:
        heading = float(rng.uniform(0.0, 360.0))
    heading %= 360.0
    start_turn = start_turn_direction(maze, maze.cell_to_world(start), heading, first_deg)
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
        "steer_gain": _uniform(rng, config.steer_gain),
        "speed_gain": _uniform(rng, config.speed_gain),
        "noise_steer": _uniform(rng, config.noise_steer),
        "noise_throttle": _uniform(rng, config.noise_throttle),
        "start_turn": float(start_turn),
    }
    ref_xy, ref_v = reference(maze, path, p)
    noise = _ou_noise(rng, max_steps, np.array([p["noise_throttle"], p["noise_steer"]]))
    p["path_length_m"] = float(len(ref_xy) * REF_DS - REF_EXTENSION)
    return EpisodePlan(attempt, seed, start, goal, maze.cell_to_world(start), maze.cell_to_world(goal),
                       heading, aligned, path, ref_xy, ref_v, noise, p)


# --- control ---------------------------------------------------------------------------------
def steady_throttle(v: np.ndarray) -> np.ndarray:
    """The throttle level D that holds speed ``v`` on a straight (drive force = resistance)."""
    resist = dynamics.CR2 * v * v + dynamics.CR0 * np.tanh(5.0 * v)
    return resist / (dynamics.CM1 - dynamics.CM2 * v)


def _controller_step(state: np.ndarray, rows: np.ndarray, ref_xy: np.ndarray, ref_v: np.ndarray,
                     ref_len: np.ndarray, idx: np.ndarray, turn: np.ndarray,
                     prm: dict[str, np.ndarray], noise: np.ndarray) -> tuple:
    """Actions ``[n, 2]`` (float32-representable) for the ``n`` active episodes ``rows`` of a batch.

    ``state``, ``idx``, ``turn``, ``noise`` and ``prm`` hold the active episodes only; ``ref_*``
    the whole batch. ``turn`` is each episode's start-turn side (+1/-1), 0 once it tracks the
    reference. Returns the actions, the new nearest-reference indices and the new ``turn``.
    """
    n = len(state)
    x, y, psi, v, D, delta = (state[:, i] for i in range(6))
    last = ref_len[rows] - 1
    win = np.minimum(idx[:, None] + np.arange(NEAREST_WINDOW), last[:, None])
    pts = ref_xy[rows[:, None], win]
    d2 = (pts[..., 0] - x[:, None]) ** 2 + (pts[..., 1] - y[:, None]) ** 2
    idx = win[np.arange(n), np.argmin(d2, axis=1)]

    look = prm["lookahead"] + prm["lookahead_time"] * v
    j = np.minimum(idx + np.ceil(look / REF_DS).astype(np.int64), last)
    tgt = ref_xy[rows, j]
    dx, dy = tgt[:, 0] - x, tgt[:, 1] - y
    course = psi + dynamics.C1 * delta
    alpha = dynamics.wrap_angle(np.arctan2(dy, dx) - course)
    dist = np.maximum(np.hypot(dx, dy), 1e-3)
    kappa = np.where(np.abs(alpha) < np.pi / 2, 2.0 * np.sin(alpha) / dist,
                     np.sign(alpha) * KAPPA_MAX)
    delta_des = np.clip(kappa / dynamics.C2, *dynamics.DELTA_LIMITS)
    turn = np.where(np.abs(alpha) > np.radians(TURN_EXIT_DEG), turn, 0.0)
    turning = turn != 0
    delta_des = np.where(turning, turn * dynamics.DELTA_LIMITS[1], delta_des)

    jp = np.minimum(idx + np.ceil(v * SPEED_PREVIEW / REF_DS).astype(np.int64), last)
    v_ref = ref_v[rows, jp]
    aligned = np.clip((np.cos(alpha) - 0.5) / 0.5, 0.0, 1.0)      # 1 on course, 0 beyond 60 deg
    ready = np.clip(1.0 - np.abs(delta_des - delta) / 0.15, 0.0, 1.0)  # wheels turned?
    v_slow = np.minimum(TURN_SPEED * ready, v_ref)
    v_des = v_slow + (v_ref - v_slow) * aligned
    # start turn: full lock first, then crawl around the tightest circle
    v_des = np.where(turning, TURN_SPEED * (np.abs(delta_des - delta) < 0.02), v_des)
    D_des = np.clip(steady_throttle(v_des) + prm["speed_gain"] * (v_des - v), *dynamics.D_LIMITS)

    u = np.empty((n, 2))
    u[:, 0] = K_D * (D_des - D) + noise[:, 0]
    u[:, 1] = prm["steer_gain"] * (delta_des - delta) + noise[:, 1]
    u = np.clip(u, dynamics.ACTION_LOW, dynamics.ACTION_HIGH).astype(np.float32).astype(np.float64)
    return u, idx, turn


_PARAM_KEYS = ("lookahead", "lookahead_time", "steer_gain", "speed_gain")


def rollout(maze: Maze, plans: list[EpisodePlan], max_steps: int, min_clearance: float = 0.0,
            on_finish: Callable[[int, str], None] | None = None) -> list[CarEpisode]:
    """Simulate ``plans`` in lock-step; one :func:`dynamics.propagate` call per step for all.

    Args:
        maze: the map every plan was made on.
        plans: episodes to run (their noise must hold at least ``max_steps`` rows).
        max_steps: steps after which an episode that has not reached its goal is a timeout.
        min_clearance: a successful episode that came closer to a wall than this [m] gets the
            status "clearance" (collision-free, but too close to keep).
        on_finish: called as ``on_finish(plan_index, status)`` when an episode ends.

    Returns:
        One :class:`CarEpisode` per plan, in order; ``status`` tells success from drops.
    """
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
    prm_all = {k: np.array([p.params[k] for p in plans]) for k in _PARAM_KEYS}
    noise_all = np.stack([p.noise[:max_steps] for p in plans])
    goals = np.stack([p.goal_xy for p in plans])

    states = np.empty((B, max_steps + 1, 6))
    actions = np.empty((B, max_steps, 2), dtype=np.float32)
    states[:, 0] = np.stack([p.start_state for p in plans])
    status = np.array(["timeout"] * B, dtype=object)
    steps = np.full(B, max_steps)
    clear = np.zeros(B)

    active = np.arange(B)
    cur = states[:, 0].copy()
    idx = np.zeros(B, dtype=np.int64)
    turn = np.array([p.params["start_turn"] for p in plans])
    for t in range(max_steps):
        prm = {k: v[active] for k, v in prm_all.items()}
        u, idx, turn = _controller_step(cur, active, ref_xy, ref_v, lengths, idx, turn, prm,
                                        noise_all[active, t])
        nxt = dynamics.propagate(cur, u[:, None])[:, 1]
        states[active, t + 1] = nxt
        actions[active, t] = u
        hit = CAR.in_collision(maze, nxt)
        reached = ~hit & (np.hypot(nxt[:, 0] - goals[active, 0], nxt[:, 1] - goals[active, 1])
                          < CAR.goal_tolerance)
        done = hit | reached
        if done.any():
            for b, h in zip(active[done], hit[done]):
                steps[b] = t + 1
                status[b] = "collision"
                if not h:
                    clear[b] = float(CAR.clearance(maze, states[b, :t + 2]).min())
                    status[b] = "success" if clear[b] >= min_clearance else "clearance"
                if on_finish is not None:
                    on_finish(int(b), status[b])
            keep = ~done
            active, cur, idx, turn = active[keep], nxt[keep], idx[keep], turn[keep]
        else:
            cur = nxt
        if active.size == 0:
            break
    if on_finish is not None:
        for b in active:
            on_finish(int(b), "timeout")
    return [CarEpisode(p, states[b, :steps[b] + 1].copy(), actions[b, :steps[b]].copy(), goals[b],
                       str(status[b]), float(clear[b])) for b, p in enumerate(plans)]


def generate(maze: Maze, n_episodes: int, seed: int, config: CarExpertConfig | None = None,
             max_steps: int = 1500, batch_size: int = 512, max_attempts: int | None = None,
             report: GenerationReport | None = None,
             progress: Callable[[str], None] | None = None) -> Iterator[list[CarEpisode]]:
    """Yield batches of successful episodes until ``n_episodes`` have been kept.

    Attempts are numbered 0, 1, 2, ...; attempt ``k`` draws everything from
    :func:`episode_seed` ``(seed, k)``, and the first ``n_episodes`` successes in attempt order
    are kept, so a seed gives the same episodes for any batch size.

    Args:
        maze: the map (the training maze for the sampler's data).
        n_episodes: successful episodes to produce.
        seed: master seed.
        config: parameter ranges; defaults to :class:`CarExpertConfig`.
        max_steps: an episode not at its goal after this many steps is dropped as a timeout.
        batch_size: episodes simulated in lock-step.
        max_attempts: give up (RuntimeError) after this many attempts; default ``3 n + 100``.
        report: filled in with attempts, kept, steps and drop reasons as the run goes.
        progress: called with the status ("success", "collision", "timeout", "clearance") of
            every attempt as it ends (a few attempts of the last batch may be simulated but not counted).

    Raises:
        ValueError: ``n_episodes``, ``max_steps`` or ``batch_size`` below 1.
        RuntimeError: too many drops (more than ``max_attempts`` attempts needed).
    """
    config = config or CarExpertConfig()

    def drop_key(ep: CarEpisode) -> str:
        return f"{ep.status}/{'aligned' if ep.plan.aligned_start else 'random-heading'}"

    yield from generate_episodes(maze, n_episodes, seed, plan_episode, rollout, config, max_steps,
                                 batch_size, max_attempts, report, progress, drop_key)


def generate_episodes(maze: Maze, n_episodes: int, seed: int, plan: Callable, simulate: Callable,
                      config, max_steps: int, batch_size: int, max_attempts: int | None,
                      report: GenerationReport | None, progress: Callable[[str], None] | None,
                      drop_key: Callable | None = None) -> Iterator[list]:
    """The attempt loop every expert shares (see :func:`generate`): ``plan(maze, config, seed,
    attempt, max_steps, free, near_wall)`` draws one attempt, ``simulate(maze, plans, max_steps,
    min_clearance, on_finish)`` runs a batch of them in lock-step and returns episodes with a
    ``status``; ``drop_key(episode)`` names a drop for ``report.dropped_by_start``."""
    if n_episodes < 1 or max_steps < 1 or batch_size < 1:
        raise ValueError("n_episodes, max_steps and batch_size must all be >= 1")
    report = report if report is not None else GenerationReport()
    max_attempts = 3 * n_episodes + 100 if max_attempts is None else max_attempts
    free = maze.free_cells()
    near = _near_wall(maze)
    attempt = 0
    while report.kept < n_episodes:
        if attempt >= max_attempts:
            raise RuntimeError(f"only {report.kept} of {n_episodes} episodes succeeded in {attempt} "
                               f"attempts; drops: {dict(report.dropped)}")
        need = n_episodes - report.kept
        # ask for a few more than needed so the last batch is rarely short
        n = min(batch_size, max_attempts - attempt, need + max(2, need // 20))
        plans = [plan(maze, config, seed, attempt + i, max_steps, free, near) for i in range(n)]
        attempt += n
        episodes = simulate(maze, plans, max_steps, config.min_clearance,
                            None if progress is None else (lambda _b, status: progress(status)))
        kept = []
        for ep in episodes:
            if report.kept + len(kept) == n_episodes:
                break   # later attempts of the batch are not counted
            report.attempts += 1
            if ep.status == "success":
                kept.append(ep)
            else:
                report.dropped[ep.status] += 1
                if drop_key is not None:
                    report.dropped_by_start[drop_key(ep)] += 1
        report.kept += len(kept)
        report.steps += sum(ep.steps for ep in kept)
        if kept:
            yield kept
