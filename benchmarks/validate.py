"""The solution validator: trusts nothing a planner says about its path.

A returned action sequence is re-simulated from the problem's start state with the robot's own
dynamics (``problem.robot.propagate``), every state is checked for collision, and the path must
enter the goal disc. As in the env, an episode ends at the first step inside the goal, so actions
after that step are not executed (and are reported as ignored). The planner's own state path, when
it returns one, must agree with the re-simulation to within :data:`POSITION_TOL_M`. The quality
metrics of a valid path are computed on the re-simulated states, never on the planner's.

The ant plans on the open floor, with the walls handled by the 2-D torso-disc check; a valid ant
path is then replayed in the maze world, the walls as MuJoCo boxes (:func:`replay_ant_in_maze_world`):
any contact between the ant and a wall makes it invalid, the replayed states must match the
open-floor re-simulation, and a leg reaching past the torso disc is reported in the message. This
runs in the supervisor after the trial, outside any timed region.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ditree_envs.problem import PlanningProblem

#: Largest allowed gap between a planner's claimed positions and the re-simulated ones [m].
POSITION_TOL_M = 1e-3
#: Slack on the action bounds (relative to the action range) for float32 round-off.
ACTION_BOUND_TOL = 1e-6
#: Largest allowed gap between the ant's maze-world replay and the open-floor re-simulation, in
#: any state component. Without a wall contact the two are the same MuJoCo steps, bit for bit.
REPLAY_STATE_TOL = 1e-9
#: Runs of steps listed where a leg reaches past the torso disc (the rest are counted).
MAX_RUNS = 4


@dataclass
class Validation:
    """The verdict on one solution and, if valid, its quality.

    Attributes:
        valid: the actions reach the goal from the start without a collision.
        message: what was checked or what failed (for the results file and the console).
        states: the re-simulated states up to the first goal step (``[k+1, n]``), or as far as
            they were simulated when invalid.
        actions: the actions that were executed (``[k, m]``).
        goal_distance_m: distance to the goal at the last executed state.
    """

    valid: bool
    message: str
    states: np.ndarray
    actions: np.ndarray
    goal_distance_m: float = float("nan")
    path_length_m: float = float("nan")
    path_duration_s: float = float("nan")
    min_clearance_m: float = float("nan")
    smoothness: float = float("nan")

    @property
    def steps(self) -> int:
        return int(len(self.actions))


def path_metrics(problem: PlanningProblem, states: np.ndarray, actions: np.ndarray) -> dict[str, float]:
    """Quality of a path at the env's dt.

    Returns:
        path_length_m: sum of the planar step lengths of the robot's position.
        path_duration_s: number of steps times dt (each state once, no repeats).
        min_clearance_m: smallest distance from the footprint to a wall along the path.
        smoothness: mean squared change of the action between consecutive steps (0 = constant).
    """
    xy = problem.robot.position(states)
    length = float(np.linalg.norm(np.diff(xy, axis=0), axis=-1).sum()) if len(xy) > 1 else 0.0
    clearance = float(np.min(problem.clearance(states))) if len(states) else float("nan")
    if len(actions) > 1:
        smooth = float(np.mean(np.sum(np.diff(actions, axis=0) ** 2, axis=-1)))
    else:
        smooth = 0.0
    return {"path_length_m": length, "path_duration_s": len(actions) * problem.dt,
            "min_clearance_m": clearance, "smoothness": smooth}


def _invalid(message: str, states: np.ndarray, actions: np.ndarray, problem: PlanningProblem) -> Validation:
    gd = float(problem.goal_distance(states[-1])) if len(states) else float("nan")
    return Validation(False, message, states, actions, goal_distance_m=gd)


def validate_solution(problem: PlanningProblem, actions, states=None) -> Validation:
    """Re-simulate ``actions`` from ``problem.start`` and check collision and goal at every step.

    Args:
        problem: a problem built independently of the planner (same scenario and seed).
        actions: ``[T, m]`` the planner's action sequence at the env's dt.
        states: optional ``[T+1, n]`` the planner's claimed state path, checked against the
            re-simulation.
    """
    m, n = problem.action_dim, problem.state_dim
    start = problem.start[None]
    try:
        acts = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        return _invalid(f"actions are not a numeric array: {exc}", start, np.zeros((0, m)), problem)
    if acts.ndim != 2 or acts.shape[1] != m:
        return _invalid(f"actions have shape {acts.shape}, expected [T, {m}]", start,
                        np.zeros((0, m)), problem)
    if not np.isfinite(acts).all():
        bad = int(np.argwhere(~np.isfinite(acts))[0, 0])
        return _invalid(f"action {bad} is not finite", start, np.zeros((0, m)), problem)
    lo, hi = np.asarray(problem.action_low, float), np.asarray(problem.action_high, float)
    tol = ACTION_BOUND_TOL * (hi - lo) + 1e-12
    out = (acts < lo - tol) | (acts > hi + tol)
    if out.any():
        t, j = (int(v) for v in np.argwhere(out)[0])
        return _invalid(f"action {t} component {j} = {acts[t, j]:.6g} is outside the bounds "
                        f"[{lo[j]:.6g}, {hi[j]:.6g}]", start, np.zeros((0, m)), problem)

    sim = problem.propagate(start, acts[None])[0] if len(acts) else start.copy()
    ok = np.asarray(problem.is_valid(sim), dtype=bool)
    reached = np.asarray(problem.goal_reached(sim), dtype=bool)
    if not reached.any():
        first_bad = int(np.argmin(ok)) if not ok.all() else None
        where = "" if first_bad is None else f"; it also collides at step {first_bad}"
        d = float(problem.goal_distance(sim[-1]))
        return _invalid(f"the path does not reach the goal: it ends {d:.3f} m from it "
                        f"(tolerance {problem.goal_tolerance} m){where}", sim, acts, problem)
    k = int(np.argmax(reached))  # the episode ends at the first step inside the goal
    if not ok[: k + 1].all():
        j = int(np.argmin(ok[: k + 1]))
        xy = np.round(problem.robot.position(sim[j]), 3).tolist()
        return _invalid(f"collision at step {j} (t = {j * problem.dt:.2f} s) at {xy}",
                        sim[: j + 1], acts[:j], problem)

    if states is not None:
        claimed = np.asarray(states, dtype=np.float64)
        if claimed.size:
            if claimed.ndim != 2 or claimed.shape[1] != n or len(claimed) != len(sim):
                return _invalid(f"the planner's state path has shape {claimed.shape} but its "
                                f"{len(acts)} actions give {len(sim)} states", sim, acts, problem)
            gap = np.linalg.norm(problem.robot.position(claimed) - problem.robot.position(sim), axis=-1)
            gap = np.where(np.isfinite(gap), gap, np.inf)
            if gap[: k + 1].max() > POSITION_TOL_M:
                j = int(np.argmax(gap[: k + 1] > POSITION_TOL_M))
                return _invalid(f"the planner's states disagree with the re-simulation: "
                                f"{gap[j]:.3g} m apart at step {j}", sim, acts, problem)

    path, executed = sim[: k + 1], acts[:k]
    tail = len(acts) - k
    msg = f"ok: {k} steps re-simulated, collision-free, goal reached at step {k}"
    if tail:
        msg += f" ({tail} action(s) after the goal ignored)"
    if _is_ant(problem):
        replay = replay_ant_in_maze_world(problem, executed, path)
        if not replay.ok:
            return _invalid(f"{replay.message} (the torso-disc check passed)",
                            path[: replay.contact_step + 1], executed[: replay.contact_step], problem)
        msg += f"; {replay.message}"
    metrics = path_metrics(problem, path, executed)
    return Validation(True, msg, path, executed, goal_distance_m=float(problem.goal_distance(path[-1])),
                      **metrics)


# --- the ant in the maze world ------------------------------------------------------------------
@dataclass
class MazeWorldReplay:
    """An ant path replayed among the maze's walls (MuJoCo boxes).

    Attributes:
        steps: env steps replayed (up to and including the first contact, if any).
        contact_step: the env step of the first ant-wall contact (None: no contact).
        contact: ``(ant geom, wall geom)`` names of that contact.
        contact_dist_m: its distance (MuJoCo lists a contact within the geoms' margins, 0.02 m
            for the ant and the walls, before they touch).
        max_deviation: largest gap between the replayed and the open-floor states, any component.
        max_reach_m: largest horizontal distance from the torso centre to the surface of any ant
            geom, over every MuJoCo step of the replay.
        reach_past_disc: the env steps at which that reach exceeded the torso disc, as runs
            ``(first, last)`` of consecutive steps (the start pose is one: its legs are straight).
        disc_radius_m: the torso disc of the collision check.
        states: ``[steps+1, 29]`` the replayed states at each env step (up to the contact).
    """

    steps: int
    contact_step: int | None
    contact: tuple[str, str] | None
    contact_dist_m: float
    max_deviation: float
    max_reach_m: float
    reach_past_disc: list[tuple[int, int]]
    disc_radius_m: float
    states: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.contact_step is None and self.max_deviation <= REPLAY_STATE_TOL

    @property
    def message(self) -> str:
        dev = f"max state deviation {self.max_deviation:.3g} from the open floor"
        if self.contact_step is not None:
            ant, wall = self.contact
            return (f"maze-world replay: wall contact at step {self.contact_step} "
                    f"(ant geom '{ant}' and wall geom '{wall}' {self.contact_dist_m:.3f} m apart), "
                    f"{dev} before it")
        if self.max_deviation > REPLAY_STATE_TOL:
            return f"maze-world replay: no wall contact, but {dev} (> {REPLAY_STATE_TOL:g})"
        msg = f"maze-world replay: no wall contact, {dev}, leg reach {self.max_reach_m:.3f} m"
        if self.reach_past_disc:
            runs = [f"{a}" if a == b else f"{a}-{b}" for a, b in self.reach_past_disc[:MAX_RUNS]]
            more = len(self.reach_past_disc) - MAX_RUNS
            where = ", ".join(runs) + (f" and {more} more" if more > 0 else "")
            word = "step" if len(runs) == 1 and "-" not in runs[0] else "steps"
            msg += f" (past the {self.disc_radius_m:g} m torso disc at {word} {where})"
        return msg


def _is_ant(problem: PlanningProblem) -> bool:
    if getattr(problem.robot, "name", None) != "ant":
        return False
    from ditree_envs.ant.robot import AntRobot  # MuJoCo loads only for ant problems

    return isinstance(problem.robot, AntRobot)


class _AntWorld:
    """The maze world's MuJoCo model with the ant's and the walls' geom ids."""

    def __init__(self, maze, model=None):
        import mujoco

        from ditree_envs.ant.robot import AntRobot

        # the env's world, solver warm start off (or a model of it with other parameters)
        self.model = model = AntRobot(maze).model if model is None else model
        torso = model.body("torso").id
        on_ant = model.body_rootid[model.geom_bodyid] == torso
        self.ant = np.flatnonzero(on_ant)
        self.is_ant = on_ant
        self.is_wall = ((model.geom_bodyid == 0) & (model.geom_type == mujoco.mjtGeom.mjGEOM_BOX))
        if not self.is_wall.any() and maze.grid.any():
            raise RuntimeError("the maze-world model has no wall geoms")
        self.torso = torso
        capsule = model.geom_type[self.ant] == mujoco.mjtGeom.mjGEOM_CAPSULE
        self.half_length = np.where(capsule, model.geom_size[self.ant, 1], 0.0)
        self.radius = model.geom_size[self.ant, 0]

    def reach(self, data) -> float:
        """Horizontal distance from the torso centre to the farthest point of any ant geom."""
        centre = data.geom_xpos[self.ant]
        axis = data.geom_xmat[self.ant].reshape(-1, 3, 3)[:, :, 2]  # a capsule's local z
        ends = np.stack([centre + self.half_length[:, None] * axis,
                         centre - self.half_length[:, None] * axis])
        rel = ends[..., :2] - data.xpos[self.torso, :2]
        return float((np.sqrt((rel ** 2).sum(axis=-1)).max(axis=0) + self.radius).max())

    def wall_contact(self, data) -> tuple[int, int, float] | None:
        """The first contact between an ant geom and a wall geom: (ant id, wall id, distance)."""
        if data.ncon == 0:
            return None
        pairs = data.contact.geom[: data.ncon]
        hit = (self.is_ant[pairs[:, 0]] & self.is_wall[pairs[:, 1]]) | \
              (self.is_wall[pairs[:, 0]] & self.is_ant[pairs[:, 1]])
        if not hit.any():
            return None
        i = int(np.argmax(hit))
        a, b = (int(g) for g in pairs[i])
        dist = float(data.contact.dist[i])
        return (a, b, dist) if self.is_ant[a] else (b, a, dist)


@lru_cache(maxsize=8)
def _ant_world(maze) -> _AntWorld:
    return _AntWorld(maze)


def maze_world(maze, model=None) -> _AntWorld:
    """The maze world of ``maze`` for :func:`replay_ant_in_maze_world`; ``model`` replaces its
    MuJoCo model by one built the same way with other parameters (a perturbed ant)."""
    return _ant_world(maze) if model is None else _AntWorld(maze, model)


def replay_ant_in_maze_world(problem: PlanningProblem, actions: np.ndarray,
                             open_floor: np.ndarray | None = None, world: _AntWorld | None = None,
                             start: np.ndarray | None = None) -> MazeWorldReplay:
    """Replay ``actions`` from ``problem.start`` in the maze world (walls as MuJoCo boxes).

    Every MuJoCo step (5 per env step) is checked twice for contacts between the ant and a wall:
    the contacts MuJoCo found inside the step, and those at the state it ends in; the leg reach
    is measured at each of those states. Stops at the first wall contact.

    Args:
        problem: an ant problem.
        actions: ``[k, 8]`` the executed actions (within bounds).
        open_floor: ``[k+1, 29]`` the open-floor states of the same actions, to compare with;
            computed here when not given (or when the problem's robot simulates the walls itself).
        world: the world to replay in (:func:`maze_world`; default: the problem maze's).
        start: the state to start from (default ``problem.start``).
    """
    import mujoco

    from ditree_envs.ant.robot import FRAME_SKIP, NQ, AntRobot

    acts = np.asarray(actions, dtype=np.float64)
    start = problem.start if start is None else np.asarray(start, dtype=np.float64)
    if open_floor is None or problem.robot.wall_contacts:
        open_floor = AntRobot().propagate(start[None], acts[None])[0]
    world = _ant_world(problem.maze) if world is None else world
    m = world.model
    d = mujoco.MjData(m)
    mujoco.mj_resetData(m, d)  # time 0, as propagate starts
    d.qpos[:] = start[:NQ]
    d.qvel[:] = start[NQ:]
    mujoco.mj_forward(m, d)
    disc = float(problem.robot.torso_radius)
    reach = [(0, world.reach(d))]  # (env step, reach) at every MuJoCo state
    contact = world.wall_contact(d)
    contact_step = 0 if contact is not None else None
    max_dev, steps = 0.0, 0
    replayed = [start.copy()]
    for t in range(1, len(acts) + 1):
        if contact is not None:
            break
        d.ctrl[:] = acts[t - 1]
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(m, d)
            contact = world.wall_contact(d)  # found inside the step (its integrator stages)
            if contact is None:
                mujoco.mj_forward(m, d)  # the state the step ends in (changes nothing after)
                contact = world.wall_contact(d)
                reach.append((t, world.reach(d)))
            if contact is not None:
                contact_step = t
                break
        steps = t
        state = np.concatenate([d.qpos, d.qvel])
        replayed.append(state)
        if contact is None:
            max_dev = max(max_dev, float(np.max(np.abs(state - open_floor[t]))))
    past = sorted({t for t, r in reach if r > disc})
    runs: list[tuple[int, int]] = []
    for t in past:
        if runs and t == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], t)
        else:
            runs.append((t, t))
    names, dist = None, float("nan")
    if contact is not None:
        names = tuple(m.geom(g).name or f"geom {g}" for g in contact[:2])
        dist = contact[2]
    return MazeWorldReplay(steps, contact_step, names, dist, max_dev, max(r for _, r in reach),
                           runs, disc, np.asarray(replayed))
