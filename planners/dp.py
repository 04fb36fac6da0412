"""DP: the standalone diffusion-policy baseline (the paper's "MPC planner", FACTS §8).

Closed-loop rollouts of the flow-matching policy from the start, always conditioned on the goal,
re-sampled every ``execute_steps`` actions. A rollout that collides (checked at every step) or runs
past ``max_steps`` is abandoned and a new one starts from the start, until a rollout reaches the
goal or the budget runs out. ``parallel_rollouts`` rollouts advance in lock-step so that one
batched policy call serves them all (the paper ran one at a time); each is independent, so the
first to reach the goal is the answer.

Tunables left at 0 take the robot's default (its ``planner_defaults["dp"]`` in the robot registry,
:mod:`ditree_envs.robots`): the car executes 8 actions per call and gives up a
rollout after 4,000 steps, the ant 2 and 1,000 (the paper's settings, FACTS §8).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ditree_envs.problem import PlanningProblem

from .base import (
    Deadline,
    PhaseTimer,
    PlanResult,
    param,
    params_dict,
    resolve_robot_defaults,
)
from .checks import Ranges, check_file, check_params, policy_names
from .tree import finish_path


@dataclass
class DPConfig:
    """DP's tunables."""

    execute_steps: int = param(0, "actions executed per policy call; 0: the robot's default "
                                  "(paper: car 8, ant 2)")
    max_steps: int = param(0, "steps before a rollout is abandoned and restarted; 0: the robot's "
                              "default (paper: 500 policy calls = car 4,000, ant 1,000 steps)")
    parallel_rollouts: int = param(8, "rollouts advanced together in one batched policy call")
    euler_steps: int = param(1, "flow-matching Euler steps per policy call (paper: 1)")
    checkpoint: str = param("", "policy checkpoint path, or 'flow' / 'student' for a shipped one "
                                "(the car also ships 'flow-onemaze' / 'student-onemaze'); "
                                "empty = the robot's default (its shipped one-step student where "
                                "one ships, else its flow policy)")

    RANGES: ClassVar[Ranges] = {"execute_steps": (0, None), "max_steps": (0, None),
                                "parallel_rollouts": (1, None), "euler_steps": (1, None)}

    def __post_init__(self) -> None:
        check_params(self, self.RANGES)
        check_file(self, "checkpoint", policy_names())


class DP:
    """Repeated goal-conditioned policy rollouts from the start."""

    name = "dp"

    def __init__(self, **params):
        self.cfg = DPConfig(**params)
        self._samplers: dict[str, object] = {}
        self._load_s: dict[str, float] = {}

    def _sampler(self, robot: str):
        if robot not in self._samplers:
            t0 = time.perf_counter()
            from .learning.sampler import FlowSampler
            c = resolve_robot_defaults(self.cfg, "dp", robot)
            self._samplers[robot] = FlowSampler(checkpoint=c.checkpoint or None, robot=robot, goal_bias=1.0,
                                                execute_steps=c.execute_steps, edge_steps=c.execute_steps,
                                                euler_steps=c.euler_steps)
            self._load_s[robot] = time.perf_counter() - t0
        return self._samplers[robot]

    def prepare(self, problem: PlanningProblem) -> None:
        """Load the policy for this problem's robot (once per planner object)."""
        self._sampler(problem.robot.name)

    def plan(self, problem: PlanningProblem, budget_s: float, seed: int) -> PlanResult:
        sampler = self._sampler(problem.robot.name)  # one-off policy load, before the clock starts
        load_s = self._load_s[problem.robot.name]
        deadline = Deadline(budget_s)
        rng = np.random.default_rng(seed)
        timer = PhaseTimer()
        c = resolve_robot_defaults(self.cfg, "dp", problem.robot.name)
        R, E = c.parallel_rollouts, c.execute_steps
        states = np.tile(problem.start, (R, 1))
        prev = np.zeros((R, problem.action_dim))
        history: list[list[np.ndarray]] = [[] for _ in range(R)]
        steps = np.zeros(R, dtype=np.intp)
        rollouts, calls, winner = R, 0, None
        while not deadline.expired():
            with timer("sampling"):
                actions = sampler.sample(problem, states, np.tile(problem.goal, (R, 1)), rng=rng,
                                         prev_actions=prev)
            calls += 1
            with timer("propagation"):
                traj = problem.propagate(states, actions)
            with timer("collision"):
                bad = ~problem.is_valid(traj[:, 1:])
                goal = problem.goal_reached(traj[:, 1:])
            for r in range(R):
                fb = int(np.argmax(bad[r])) if bad[r].any() else E
                fg = int(np.argmax(goal[r])) if goal[r].any() else E
                if fg < fb:
                    history[r].append(actions[r, :fg + 1])
                    winner = r
                    break
                if fb < E or steps[r] + E >= c.max_steps:  # restart this rollout from the start
                    states[r], prev[r], steps[r] = problem.start, 0.0, 0
                    history[r] = []
                    rollouts += 1
                    continue
                history[r].append(actions[r])
                states[r], prev[r] = traj[r, -1], actions[r, -1]
                steps[r] += E
            if winner is not None:
                break
        common = dict(iterations=calls, tree_size=0, time_split=dict(timer.totals), params=params_dict(c),
                      implementation="ditree DP (flow policy rollouts)",
                      extra={"rollouts": rollouts, "policy_load_s": load_s,
                             "policy_backend": sampler.policy.backend})
        if winner is None:
            return PlanResult.failure(problem, **common)
        return finish_path(problem, np.concatenate(history[winner], axis=0), deadline.elapsed(), common)
