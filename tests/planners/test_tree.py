"""The tree backbone's last step, :func:`planners.tree.finish_path`: the path it returns is the
re-simulation of the actions, and a path that fails on re-simulation is reported as a failure."""

from __future__ import annotations

import numpy as np
import pytest

from ditree_envs.car.robot import CAR
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem
from planners.tree import finish_path

OPEN = [[1] * 12] + [[1] + [0] * 10 + [1] for _ in range(3)] + [[1] * 12]
WALLED = [row[:5] + [1] + row[6:] for row in OPEN]  # a wall across the room at column 5


def _problem(grid) -> PlanningProblem:
    maze = Maze.load(grid, name="room")
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world((2, 1))),
                           maze.cell_to_world((2, 9)), CAR.goal_tolerance, name="room")


def _common() -> dict:
    return {"iterations": 7, "tree_size": 5, "params": {"goal_bias": 0.1}, "implementation": "test",
            "extra": {"nodes_added": 5}}


ACTIONS = np.tile([10.0, 0.0], (400, 1))  # full throttle, wheels straight: past the goal


def test_a_path_that_resimulates_into_the_goal_is_cut_at_its_first_goal_state():
    problem = _problem(OPEN)
    res = finish_path(problem, ACTIONS, 0.25, _common())
    assert res.success and res.time_to_solution_s == 0.25
    k = len(res.actions)
    assert 0 < k < len(ACTIONS) and res.states.shape == (k + 1, problem.state_dim)
    np.testing.assert_array_equal(res.states, problem.propagate(problem.start[None], ACTIONS[None, :k])[0])
    assert problem.goal_reached(res.states[-1:])[0] and not problem.goal_reached(res.states[:-1]).any()
    assert "resimulation_failed" not in res.extra and res.extra["nodes_added"] == 5


@pytest.mark.parametrize("grid, actions, why", [
    (WALLED, ACTIONS, "reaches the goal through a wall"),
    (OPEN, ACTIONS[:100], "stops short of the goal"),
])
def test_a_path_that_fails_on_resimulation_is_a_failure(grid, actions, why):
    problem = _problem(grid)
    sim = problem.propagate(problem.start[None], actions[None])[0]
    assert problem.goal_reached(sim).any() == (grid is WALLED), why
    res = finish_path(problem, actions, 0.25, _common())
    assert not res.success, why
    assert res.extra["resimulation_failed"] is True and res.extra["nodes_added"] == 5
    assert res.states.shape == (0, problem.state_dim) and res.actions.shape == (0, problem.action_dim)
    assert np.isnan(res.time_to_solution_s)
    assert (res.iterations, res.tree_size, res.params) == (7, 5, {"goal_bias": 0.1})
