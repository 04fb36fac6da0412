"""The solution validator: trusts nothing a planner says about its path.

A returned action sequence is re-simulated from the problem's start state with the robot's own
dynamics (``problem.robot.propagate``), every state is checked for collision, and the path must
enter the goal disc. As in the env, an episode ends at the first step inside the goal, so actions
after that step are not executed (and are reported as ignored). The planner's own state path, when
it returns one, must agree with the re-simulation to within :data:`POSITION_TOL_M`. The quality
metrics of a valid path are computed on the re-simulated states, never on the planner's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ditree_envs.problem import PlanningProblem

#: Largest allowed gap between a planner's claimed positions and the re-simulated ones [m].
POSITION_TOL_M = 1e-3
#: Slack on the action bounds (relative to the action range) for float32 round-off.
ACTION_BOUND_TOL = 1e-6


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
    metrics = path_metrics(problem, path, executed)
    return Validation(True, msg, path, executed, goal_distance_m=float(problem.goal_distance(path[-1])),
                      **metrics)
