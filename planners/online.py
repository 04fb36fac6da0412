"""Online replanning (receding horizon): an executor around any registered planner, not a Planner.

:class:`OnlineExecutor` plans, executes the first ``execute_s`` seconds of the plan on the real
system (a callable it is given: the planner's model is not the world), then plans again from the
state it reached with what is left of the planning budget, until the goal is reached, the robot
collides, a plan fails, or a limit (replans, executed time) is hit. The planner sees only
:class:`~ditree_envs.problem.PlanningProblem`\\ s, each the original with another start.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ditree_envs.problem import PlanningProblem

from .base import Planner, PlanResult

#: ``execute(state[n], planned_states[k+1, n], planned_actions[k, m]) -> (states[j+1, n], collided)``:
#: the world executes the next ``k`` steps of the plan from ``state`` (replaying the actions, or
#: tracking the planned states with a controller) and returns the states it went through, ``j = k``
#: unless it stopped at a collision.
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
    """

    execute_s: float = 2.0
    budget_s: float = 120.0
    max_replans: int = 100
    max_time_s: float | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.execute_s) and self.execute_s > 0):
            raise ValueError(f"execute_s must be > 0 seconds, got {self.execute_s}")
        if not (np.isfinite(self.budget_s) and self.budget_s > 0):
            raise ValueError(f"budget_s must be > 0 seconds, got {self.budget_s}")
        if self.max_replans < 0:
            raise ValueError(f"max_replans must be >= 0, got {self.max_replans}")
        if self.max_time_s is not None and not self.max_time_s > 0:
            raise ValueError(f"max_time_s must be > 0 seconds, got {self.max_time_s}")


@dataclass
class OnlineResult:
    """What an online run did.

    Attributes:
        states: ``[K+1, n]`` the executed states, start first.
        reached, collided: the goal was reached / the robot collided.
        stop: why the loop ended ("goal", "collision", "plan failed", "budget", "replans",
            "time", "start in collision").
        replans: plans made after the first.
        planning_s: planning time used (the first plan included unless it was given).
        plans: the executed prefix of each plan, as ``(start step, states)``, for drawing.
    """

    states: np.ndarray
    reached: bool
    collided: bool
    stop: str
    replans: int
    planning_s: float
    plans: list[tuple[int, np.ndarray]] = field(default_factory=list)


class OnlineExecutor:
    """Receding-horizon execution of a planner's plans (see the module docstring)."""

    def __init__(self, planner: Planner, cfg: OnlineConfig | None = None):
        self.planner = planner
        self.cfg = cfg or OnlineConfig()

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
        while True:
            if plan is None:
                left = cfg.budget_s - used
                if left <= 0:
                    return self._result(executed, False, False, "budget", replans, used, plans)
                try:
                    sub = dataclasses.replace(problem, start=state)
                except ValueError:  # the planner's model finds the reached state in collision
                    return self._result(executed, False, False, "start in collision", replans, used, plans)
                t0 = time.perf_counter()
                plan = self.planner.plan(sub, left, seed + replans)
                used += time.perf_counter() - t0
                if not plan.success or len(plan.actions) == 0:
                    return self._result(executed, False, False, "plan failed", replans, used, plans)
            if limit_steps is None:
                t_max = cfg.max_time_s if cfg.max_time_s is not None else 3.0 * len(plan.actions) * problem.dt
                limit_steps = max(1, int(round(t_max / problem.dt)))
            n = min(k, limit_steps - step, len(plan.actions))
            acts = np.asarray(plan.actions)[:n]
            plans.append((step, np.asarray(plan.states)))
            states, collided = execute(state, np.asarray(plan.states)[: n + 1], acts)
            reached = np.asarray(problem.goal_reached(states[1:]), dtype=bool)
            if reached.any():
                j = int(np.argmax(reached)) + 1
                executed.append(states[1: j + 1])
                return self._result(executed, True, False, "goal", replans, used, plans)
            executed.append(states[1:])
            step += len(states) - 1
            state = states[-1].copy()
            if collided:
                return self._result(executed, False, True, "collision", replans, used, plans)
            if step >= limit_steps:
                return self._result(executed, False, False, "time", replans, used, plans)
            if len(states) - 1 < len(acts):  # the world stopped early without saying why
                return self._result(executed, False, True, "collision", replans, used, plans)
            if replans >= cfg.max_replans:
                return self._result(executed, False, False, "replans", replans, used, plans)
            replans += 1
            plan = None

    @staticmethod
    def _result(executed, reached, collided, stop, replans, used, plans) -> OnlineResult:
        return OnlineResult(np.concatenate(executed), reached, collided, stop, replans, used, plans)
