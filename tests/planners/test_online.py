"""The receding-horizon executor: replans from the reached state until the goal or a limit."""

from __future__ import annotations

import numpy as np
import pytest

from ditree_envs.car.env import CarMazeEnv
from planners.base import PlanResult
from planners.online import OnlineConfig, OnlineExecutor, _Guide

GRID = [[1] * 12] + [[1] + [0] * 10 + [1]] * 3 + [[1] * 12]


def open_problem():
    env = CarMazeEnv(maze_map=GRID, start_cell=(2, 1), start_heading_deg=0.0, goal_cell=(2, 9))
    env.reset(seed=0)
    return env.unwrapped.planning_problem()


class Straight:
    """Drives straight at constant throttle from wherever it starts; counts its calls."""

    name = "straight"

    def __init__(self, fail_after: int | None = None):
        self.calls = []
        self.goals = []
        self.fail_after = fail_after

    def plan(self, problem, budget_s, seed):
        self.calls.append((problem.start.copy(), budget_s, seed))
        self.goals.append(problem.goal.copy())
        if self.fail_after is not None and len(self.calls) > self.fail_after:
            return PlanResult.failure(problem)
        actions = np.tile([3.0, 0.0], (600, 1))
        states = problem.propagate(problem.start[None], actions[None])[0]
        return PlanResult.solved(problem, states, actions, 0.0)


def drifting_world(problem, drift=(0.0, 0.004)):
    """The real car: the model's steps plus a sideways drift the planner does not know about."""
    def run(state, states, actions):
        out = [state]
        for a in actions:
            nxt = problem.propagate(out[-1][None], a[None, None])[0, 1]
            nxt[:2] += drift
            out.append(nxt)
            if not problem.is_valid(nxt[None])[0]:
                return np.array(out), True
        return np.array(out), False
    return run


def test_replans_from_the_reached_state_until_the_goal():
    problem = open_problem()
    planner = Straight()
    res = OnlineExecutor(planner, OnlineConfig(execute_s=0.5, budget_s=60)).run(
        problem, 10, drifting_world(problem, (0.0, 0.0005)))
    assert res.reached and res.stop == "goal" and res.replans >= 2
    assert len(planner.calls) == res.replans + 1
    # every replan starts where the executed path was at that moment, with seed + i
    k = int(round(0.5 / problem.dt))
    for i, (start, budget, seed) in enumerate(planner.calls):
        np.testing.assert_array_equal(start, res.states[i * k])
        assert seed == 10 + i and budget <= 60
    assert problem.goal_reached(res.states[-1][None])[0]


def test_open_loop_drifts_into_the_wall_where_nothing_replans():
    problem = open_problem()
    planner = Straight()
    first = planner.plan(problem, 60, 0)
    res = OnlineExecutor(planner, OnlineConfig(execute_s=1000, budget_s=60, max_replans=0)).run(
        problem, 0, drifting_world(problem, (0.0, 0.01)), first_plan=first)
    assert res.collided and res.stop == "collision" and res.replans == 0


def test_a_failed_replan_and_a_spent_budget_stop_the_run():
    problem = open_problem()
    res = OnlineExecutor(Straight(fail_after=1), OnlineConfig(execute_s=0.5, fallback=False)).run(
        problem, 0, drifting_world(problem, (0.0, 0.0)))
    assert res.stop == "plan failed" and not res.reached and res.failed_replans == 1
    # with the fallback (the default) the run goes on with the plan it has, and tries again
    res = OnlineExecutor(Straight(fail_after=1), OnlineConfig(execute_s=0.5)).run(
        problem, 0, drifting_world(problem, (0.0, 0.0)))
    first = Straight().plan(problem, 60, 0)
    assert res.reached and res.failed_replans == res.replans >= 2
    np.testing.assert_allclose(res.states, first.states[: len(res.states)])
    # a reached state the planner's model finds in collision (a world that checks nothing drifts
    # the car into the wall) cannot be planned from: a failed replan too
    def unchecked(state, states, actions):
        out = [state]
        for a in actions:
            out.append(problem.propagate(out[-1][None], a[None, None])[0, 1] + np.r_[0.0, 0.02, [0.0] * 4])
        return np.array(out), False
    res = OnlineExecutor(Straight(), OnlineConfig(execute_s=0.5, fallback=False)).run(problem, 0, unchecked)
    assert res.stop == "start in collision" and res.failed_replans == 1
    assert not problem.is_valid(res.states[-1][None])[0]
    res = OnlineExecutor(Straight(), OnlineConfig(execute_s=0.5)).run(problem, 0, unchecked)
    assert res.failed_replans > 1 and not res.reached
    res = OnlineExecutor(Straight(), OnlineConfig(execute_s=0.5, max_replans=1)).run(
        problem, 0, drifting_world(problem, (0.0, 0.0)))
    assert res.stop == "replans" and res.replans == 1


def test_a_failed_replan_is_retried_with_the_retry_planners_in_turn():
    problem = open_problem()
    world = drifting_world(problem, (0.0, 0.0005))
    never, rescuer = Straight(fail_after=0), Straight()
    res = OnlineExecutor(Straight(fail_after=1), OnlineConfig(execute_s=0.5, fallback=False),
                         retry=[never, rescuer]).run(problem, 7, world)
    # every replan but the first planner's first fails; the retries start from the same state
    # towards the same goal with the same seed, the first that plans is executed
    assert res.reached and res.stop == "goal" and res.failed_replans == 0
    assert res.retried == res.rescued == res.replans >= 2
    assert len(never.calls) == len(rescuer.calls) == res.replans
    for (s1, _, seed1), (s2, _, seed2), g1, g2 in zip(never.calls, rescuer.calls, never.goals, rescuer.goals):
        np.testing.assert_array_equal(s1, s2)
        np.testing.assert_array_equal(g1, g2)
        assert seed1 == seed2
    # each retry has its own cap, the first planner keeps plan_budget_s
    never, rescuer, first = Straight(fail_after=0), Straight(), Straight(fail_after=1)
    OnlineExecutor(first, OnlineConfig(execute_s=0.5, plan_budget_s=0.5, retry_budget_s=2.0),
                   retry=[never, rescuer]).run(problem, 7, world)
    assert {c[1] for c in first.calls} == {0.5} and {c[1] for c in never.calls + rescuer.calls} == {2.0}
    # retries that fail too: the replan failed (and without the fallback, the run stops)
    res = OnlineExecutor(Straight(fail_after=1), OnlineConfig(execute_s=0.5, fallback=False),
                         retry=[Straight(fail_after=0)]).run(problem, 7, world)
    assert res.stop == "plan failed" and res.retried == 1 and res.rescued == 0 and res.failed_replans == 1
    # a first plan the executor makes is retried too
    first = Straight()
    res = OnlineExecutor(Straight(fail_after=0), OnlineConfig(execute_s=0.5, max_replans=0),
                         retry=[first]).run(problem, 7, world)
    assert res.stop == "replans" and len(first.calls) == 1 and res.retried == res.rescued == 1


def test_a_plan_that_still_works_from_the_reached_state_is_kept():
    problem = open_problem()
    planner = Straight()
    cfg = OnlineConfig(execute_s=0.5, keep_s=0.5)
    # no drift: the rest of the first plan, run again from each reached state, is the plan
    res = OnlineExecutor(planner, cfg).run(problem, 0, drifting_world(problem, (0.0, 0.0)))
    # (but for the last half second, shorter than keep_s)
    assert res.reached and res.replans <= 1 and res.kept >= 2 and len(planner.calls) == res.replans + 1
    # a drift towards the wall: the rest, run again from where the car is, drifts with it; with
    # a margin wider than the car's clearance (the rest may then go no deeper than half of it,
    # as a plan from there would) it is never kept, and the car replans after every segment
    loose = OnlineExecutor(Straight(), cfg).run(problem, 0, drifting_world(problem, (0.0, 0.002)))
    tight = OnlineExecutor(Straight(), OnlineConfig(execute_s=0.5, keep_s=0.5, keep_margin_m=0.8)).run(
        problem, 0, drifting_world(problem, (0.0, 0.002)))
    assert loose.reached and tight.reached and loose.kept >= 2 and tight.kept == 0
    assert tight.replans == loose.replans + loose.kept
    # a rest shorter than keep_s is not kept
    res = OnlineExecutor(Straight(), OnlineConfig(execute_s=0.5, keep_s=1000.0)).run(
        problem, 0, drifting_world(problem, (0.0, 0.0)))
    assert res.kept == 0 and res.replans >= 2
    with pytest.raises(ValueError, match="keep_margin_m"):
        OnlineConfig(keep_margin_m=-1.0)
    with pytest.raises(ValueError, match="keep_s"):
        OnlineConfig(keep_s=0.0)


def test_replanning_on_deviation_keeps_a_plan_the_robot_stays_on():
    problem = open_problem()
    planner = Straight()
    first = planner.plan(problem, 60, 0)
    cfg = OnlineConfig(execute_s=0.5, budget_s=60, replan_deviation_m=0.05)
    # no drift: the first plan is executed to the goal, segment after segment, never replaced
    res = OnlineExecutor(planner, cfg).run(problem, 0, drifting_world(problem, (0.0, 0.0)), first_plan=first)
    assert res.reached and res.replans == 0 and len(planner.calls) == 1
    np.testing.assert_allclose(res.states, first.states[: len(res.states)])
    # a drift of 0.5 mm per step leaves the plan by 5 cm every 100 steps: replans, though fewer
    # than one per 0.5 s segment
    always = OnlineExecutor(Straight(), OnlineConfig(execute_s=0.5, budget_s=60)).run(
        problem, 0, drifting_world(problem, (0.0, 0.0005)), first_plan=first)
    res = OnlineExecutor(Straight(), cfg).run(problem, 0, drifting_world(problem, (0.0, 0.0005)),
                                              first_plan=first)
    assert 0 < res.replans < always.replans


def test_local_goals_follow_the_first_plan():
    problem = open_problem()
    planner = Straight()
    first = planner.plan(problem, 60, 0)
    cfg = OnlineConfig(execute_s=0.5, budget_s=60, local_goal_m=1.0, plan_budget_s=2.0)
    res = OnlineExecutor(planner, cfg).run(problem, 0, drifting_world(problem, (0.0, 0.0005)),
                                           first_plan=first)
    assert res.reached and res.replans >= 2
    k = int(round(0.5 / problem.dt))
    far = 0
    replans = list(zip(planner.calls[1:], planner.goals[1:], strict=True))  # [0]: the first plan
    for i, ((start, budget, _), goal) in enumerate(replans):
        assert budget <= 2.0
        np.testing.assert_array_equal(start, res.states[(i + 1) * k])
        if not np.array_equal(goal, problem.goal):  # the last stretch aims at the goal itself
            far += 1
            assert goal[1] == pytest.approx(first.states[0, 1], abs=1e-6)  # a point of the first plan
            assert 0.9 < goal[0] - start[0] < 1.1  # 1 m along the plan, which runs along +x
    assert far >= 1
    # less than the local-goal distance left of the first plan: the goal itself
    guide = _Guide(problem, first.states[:100], 1.0)
    assert not np.array_equal(guide.goal(first.states[10]), problem.goal)
    for i in range(15, 100, 5):  # one call per segment, as the executor makes them
        goal = guide.goal(first.states[i])
    np.testing.assert_array_equal(goal, problem.goal)


@pytest.mark.parametrize("kw", [{"execute_s": 0}, {"budget_s": -1}, {"max_replans": -1},
                                {"max_time_s": 0}, {"replan_deviation_m": 0.0},
                                {"local_goal_m": -1.0}, {"plan_budget_s": float("nan")}])
def test_bad_settings_are_named(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        OnlineConfig(**kw)
