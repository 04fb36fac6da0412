"""Online replanning (receding horizon): an executor around any registered planner, not a Planner.

:class:`OnlineExecutor` plans, executes the first ``execute_s`` seconds of the plan on the real
system (a callable it is given: the planner's model is not the world), then plans again from the
state it reached with what is left of the planning budget, until the goal is reached, the robot
collides, a plan fails, or a limit (replans, executed time) is hit. With
:attr:`OnlineConfig.replan_deviation_m` it replans only when needed: while the reached position
stays that close to the current plan, the next segment continues the plan from its nearest
point. With :attr:`OnlineConfig.local_goal_m` a replan does not aim at the goal but at a point
of the first plan (the global plan) that far ahead of the robot, the way a navigation stack's
local planner follows its global plan: a short query from a moving, off-plan state is solved in
a fraction of the time of the whole one. With :attr:`OnlineConfig.fallback` a failed replan does
not end the run: the plan being executed goes on, and with ``retry`` planners (the same planner
with other settings, such as a smaller margin) a failed replan is tried again at once from the
same state before it falls back. With :attr:`OnlineConfig.keep_s` a segment is followed by a
replan only when the rest of the plan, run again from the reached state on the planner's model,
no longer works (it leaves the valid states or no longer leads to its goal). The planner sees only
:class:`~ditree_envs.problem.PlanningProblem`\\ s, each the original with another start (and
goal).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ditree_envs.problem import PlanningProblem, arc_length

from .base import Planner, PlanResult

#: ``execute(state[n], planned_states[K+1, n], planned_actions[k, m]) -> (states[j+1, n], collided)``:
#: the world executes ``k`` steps from ``state`` (replaying the actions, or tracking the planned
#: states with a controller) and returns the states it went through, ``j = k`` unless it stopped at
#: a collision. ``planned_states`` is the rest of the plan from the segment's first step
#: (``K >= k``), for a tracker that looks ahead; the segment's own states are its first ``k + 1``.
Execute = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, bool]]


@dataclass(frozen=True)
class OnlineConfig:
    """Limits of the receding-horizon loop.

    Attributes:
        execute_s: seconds of each plan executed before replanning (shorter: more replans,
            more planning time, smaller drift between plan and world).
        budget_s: planning time for the whole run; each replan gets what is left.
        max_replans: replans after the first plan.
        max_time_s: executed time after which the run stops (None: 3x the first plan's duration).
        replan_deviation_m: None: replan after every segment. A distance: after a segment, keep
            the current plan (continued from its point nearest the robot) while the robot is within
            this distance of it, and replan only when it is farther or the plan is used up.
        local_goal_m: None: every replan aims at the problem's goal. A distance: a replan aims at
            the first point of the first plan, beyond its point nearest the robot, that is this
            far from the robot in a straight line (so the goal disc never holds the robot), or
            at the goal when no such point is left.
        plan_budget_s: planning time of one replan at most (None: all that is left of
            ``budget_s``).
        retry_budget_s: planning time of each retry of a failed replan at most (None: as
            ``plan_budget_s``); see :class:`OnlineExecutor`'s ``retry``.
        keep_s: None: off. Seconds: after a segment, the rest of the plan being executed is run
            again from the reached state on the planner's model (its actions, open loop); while
            that run is valid (with ``keep_margin_m``), still comes within ``keep_tolerance_m``
            of the goal the plan was made for, and has at least ``keep_s`` seconds left, it is
            the plan (up to that point; no replan). Its time counts as planning.
        keep_margin_m: the clearance from the walls a kept plan keeps (as a planner's ``margin``).
        keep_tolerance_m: how near a kept plan must come to the goal it was made for (None: into
            its disc, ``problem.goal_tolerance``). A local goal is a waypoint, and a plan made to
            end just inside its disc misses it after a few centimetres of drift: a wider
            tolerance keeps such plans, the next replan aiming past the waypoint anyway; the
            problem's own goal is always the disc.
        fallback: when a replan fails (no plan, or the reached state is in collision for the
            planner's model), go on with the rest of the plan being executed (as an MPC shifts
            its last solution when the solver fails) and try again after the next segment; the
            run stops ("plan failed", "start in collision") only when that plan is used up too.
    """

    execute_s: float = 2.0
    budget_s: float = 120.0
    max_replans: int = 1000
    max_time_s: float | None = None
    replan_deviation_m: float | None = None
    local_goal_m: float | None = None
    plan_budget_s: float | None = None
    retry_budget_s: float | None = None
    keep_s: float | None = None
    keep_margin_m: float = 0.0
    keep_tolerance_m: float | None = None
    fallback: bool = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.execute_s) and self.execute_s > 0):
            raise ValueError(f"execute_s must be > 0 seconds, got {self.execute_s}")
        if not (np.isfinite(self.budget_s) and self.budget_s > 0):
            raise ValueError(f"budget_s must be > 0 seconds, got {self.budget_s}")
        if self.max_replans < 0:
            raise ValueError(f"max_replans must be >= 0, got {self.max_replans}")
        if self.max_time_s is not None and not self.max_time_s > 0:
            raise ValueError(f"max_time_s must be > 0 seconds, got {self.max_time_s}")
        if self.replan_deviation_m is not None and not (np.isfinite(self.replan_deviation_m)
                                                        and self.replan_deviation_m > 0):
            raise ValueError(f"replan_deviation_m must be > 0 metres or None, got {self.replan_deviation_m}")
        if not (np.isfinite(self.keep_margin_m) and self.keep_margin_m >= 0):
            raise ValueError(f"keep_margin_m must be >= 0 metres, got {self.keep_margin_m}")
        for name in ("local_goal_m", "plan_budget_s", "retry_budget_s", "keep_s", "keep_tolerance_m"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0 or None, got {v}")


@dataclass
class OnlineResult:
    """What an online run did.

    Attributes:
        states: ``[K+1, n]`` the executed states, start first.
        reached, collided: the goal was reached / the robot collided.
        stop: why the loop ended ("goal", "collision", "plan failed", "budget", "replans",
            "time", "start in collision").
        replans: plans made after the first (failed ones included).
        failed_replans: replans that found no plan (the run went on with the previous one).
        retried: plans ``planner`` found none for, that the ``retry`` planners tried.
        rescued: those of them a ``retry`` planner found a plan for.
        kept: segments after which the rest of the plan, run again from the reached state, was
            kept instead of a replan (``keep_s``).
        planning_s: planning time used (the first plan included unless it was given).
        plans: the executed prefix of each plan, as ``(start step, states)``, for drawing.
    """

    states: np.ndarray
    reached: bool
    collided: bool
    stop: str
    replans: int
    planning_s: float
    failed_replans: int = 0
    retried: int = 0
    rescued: int = 0
    kept: int = 0
    plans: list[tuple[int, np.ndarray]] = field(default_factory=list)


class OnlineExecutor:
    """Receding-horizon execution of a planner's plans (see the module docstring)."""

    def __init__(self, planner: Planner, cfg: OnlineConfig | None = None, retry: Sequence[Planner] = ()):
        """Args:
            planner: plans every replan (and the first plan unless one is given).
            cfg: the loop's limits.
            retry: planners tried in turn, from the same state and towards the same goal, when a
                plan of ``planner`` finds no plan (each with the per-replan budget, all of it
                counted); the first plan found is executed. A given ``first_plan`` is not retried.
        """
        self.planner = planner
        self.cfg = cfg or OnlineConfig()
        self.retry = tuple(retry)

    def run(self, problem: PlanningProblem, seed: int, execute: Execute,
            first_plan: PlanResult | None = None) -> OnlineResult:
        """Plan and execute from ``problem.start`` until the goal or a limit.

        Args:
            problem: the planning problem (the planner's model of the world).
            seed: seed of the first plan; replan ``i`` uses ``seed + i``.
            execute: runs actions on the world (see :data:`Execute`).
            first_plan: a plan already made from ``problem.start`` (its time is not counted).
        """
        cfg = self.cfg
        k = max(1, int(round(cfg.execute_s / problem.dt)))
        state = problem.start.copy()
        executed = [state[None]]
        plans: list[tuple[int, np.ndarray]] = []
        used = 0.0
        replans = 0
        step = 0
        limit_steps = None
        plan = first_plan
        offset = 0  # the current plan's step where the next segment starts
        guide: _Guide | None = None  # the first plan, which local goals follow
        previous = None  # (plan, step, target) where the plan being executed goes on, for cfg.fallback
        failed = retried = rescued = kept = 0
        target = problem.goal  # the goal the plan being executed was made for

        def done(reached: bool, collided: bool, stop: str) -> OnlineResult:
            return OnlineResult(np.concatenate(executed), reached, collided, stop, replans, used,
                                failed_replans=failed, retried=retried, rescued=rescued, kept=kept,
                                plans=plans)

        while True:
            if plan is None:
                left = cfg.budget_s - used
                if left <= 0:
                    return done(False, False, "budget")
                goal = problem.goal if guide is None else guide.goal(state)
                target = goal
                plan, why, took = self._replan(self.planner, problem, state, goal, left, seed + replans)
                used += took
                if why == "plan failed" and self.retry:
                    retried += 1
                    for alt in self.retry:
                        if used >= cfg.budget_s:
                            break
                        plan, why, took = self._replan(alt, problem, state, goal, cfg.budget_s - used,
                                                       seed + replans, retry=True)
                        used += took
                        if not why:
                            rescued += 1
                            break
                if why:
                    failed += 1
                    if previous is None or previous[1] >= len(previous[0].actions):
                        return done(False, False, why)
                    plan, offset, target = previous  # go on with the plan being executed
            if guide is None and cfg.local_goal_m is not None:
                guide = _Guide(problem, np.asarray(plan.states), cfg.local_goal_m)
            if limit_steps is None:
                t_max = cfg.max_time_s if cfg.max_time_s is not None else 3.0 * len(plan.actions) * problem.dt
                limit_steps = max(1, int(round(t_max / problem.dt)))
            plan_states = np.asarray(plan.states)[offset:]
            n = min(k, limit_steps - step, len(plan.actions) - offset)
            acts = np.asarray(plan.actions)[offset: offset + n]
            if offset == 0:
                plans.append((step, np.asarray(plan.states)))
            states, collided = execute(state, plan_states, acts)
            reached = np.asarray(problem.goal_reached(states[1:]), dtype=bool)
            if reached.any():
                j = int(np.argmax(reached)) + 1
                executed.append(states[1: j + 1])
                return done(True, False, "goal")
            executed.append(states[1:])
            step += len(states) - 1
            state = states[-1].copy()
            if collided:
                return done(False, True, "collision")
            if step >= limit_steps:
                return done(False, False, "time")
            if len(states) - 1 < len(acts):  # the world stopped early without saying why
                return done(False, True, "collision")
            if cfg.replan_deviation_m is not None:
                near = self._nearest(problem, plan_states, state, 2 * n + 1)
                if near is not None and offset + near < len(plan.actions):
                    offset += near
                    continue
            if cfg.keep_s is not None:
                t0 = time.perf_counter()
                rest = self._keep(problem, state, np.asarray(plan.actions)[offset + n:], target)
                used += time.perf_counter() - t0
                if rest is not None:
                    kept += 1
                    plan, offset = rest, 0
                    continue
            if replans >= cfg.max_replans:
                return done(False, False, "replans")
            replans += 1
            previous = (plan, offset + n, target) if cfg.fallback else None
            plan, offset = None, 0

    def _replan(self, planner: Planner, problem: PlanningProblem, state: np.ndarray, goal: np.ndarray,
                budget_s: float, seed: int, retry: bool = False) -> tuple[PlanResult | None, str, float]:
        """(plan, why it failed: "" or "start in collision" or "plan failed", seconds planned)."""
        try:
            sub = dataclasses.replace(problem, start=state, goal=goal)
        except ValueError:  # the planner's model finds the reached state in collision
            return None, "start in collision", 0.0
        cap = self.cfg.plan_budget_s
        if retry and self.cfg.retry_budget_s is not None:
            cap = self.cfg.retry_budget_s
        if cap is not None:
            budget_s = min(budget_s, cap)
        t0 = time.perf_counter()
        plan = planner.plan(sub, budget_s, seed)
        took = time.perf_counter() - t0
        return plan, "" if plan.success and len(plan.actions) else "plan failed", took

    def _keep(self, problem: PlanningProblem, state: np.ndarray, actions: np.ndarray,
              target: np.ndarray) -> PlanResult | None:
        """The rest of a plan run again from ``state`` on the planner's model, or None when it is
        too short, leaves the valid states (those of the replans' problem from ``state``, with
        ``keep_margin_m``) or no longer comes within the keep tolerance of ``target``."""
        if len(actions) * problem.dt < self.cfg.keep_s:
            return None
        try:
            keeper = dataclasses.replace(problem, start=state, goal=target, margin=self.cfg.keep_margin_m)
        except ValueError:  # the reached state is in collision for the model: a replan says so
            return None
        states = keeper.propagate(state[None], actions[None])[0]
        tol = self.cfg.keep_tolerance_m
        if tol is None or np.array_equal(target, problem.goal):
            tol = problem.goal_tolerance
        near = keeper.goal_distance(states[1:]) < tol
        if not near.any():
            return None
        j = int(np.argmax(near)) + 1  # up to the first state in the target's disc
        if not keeper.is_valid(states[1: j + 1]).all():
            return None
        return PlanResult(True, states[: j + 1], actions[:j])

    def _nearest(self, problem: PlanningProblem, plan_states: np.ndarray, state: np.ndarray,
                 window: int) -> int | None:
        """The index of the planned state (among the first ``window``) nearest to ``state``'s
        position, or None when it is farther than ``replan_deviation_m``."""
        xy = problem.robot.position(plan_states[:window])
        d = np.linalg.norm(xy - problem.robot.position(state[None])[0], axis=1)
        i = int(np.argmin(d))
        return i if d[i] <= self.cfg.replan_deviation_m else None


class _Guide:
    """Local goals along a global plan: the first point beyond the plan's point nearest the robot
    (searched forward from the last one, so a path passing near itself is not skipped) that is
    ``ahead_m`` from the robot."""

    def __init__(self, problem: PlanningProblem, states: np.ndarray, ahead_m: float):
        self.problem = problem
        self.xy = problem.robot.position(states)
        self.arc = arc_length(self.xy)
        self.ahead_m = float(ahead_m)
        self.progress = 0

    def goal(self, state: np.ndarray) -> np.ndarray:
        here = self.problem.robot.position(state[None])[0]
        # forward search up to twice the local-goal distance along the plan
        hi = int(np.searchsorted(self.arc, self.arc[self.progress] + 2 * self.ahead_m)) + 1
        d = np.linalg.norm(self.xy[self.progress: hi] - here, axis=1)
        self.progress += int(np.argmin(d))
        far = np.flatnonzero(np.linalg.norm(self.xy[self.progress:] - here, axis=1) >= self.ahead_m)
        if len(far) == 0 or self.progress + far[0] >= len(self.xy) - 1:
            return self.problem.goal.copy()
        return self.xy[self.progress + far[0]].copy()
