"""PlanResult measures its own path: length and duration without the harness."""

from __future__ import annotations

import math

import numpy as np

from benchmarks.validate import validate_solution
from ditree_envs.car.robot import CAR
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem
from planners import make_planner

OPEN = [[1] * 9] + [[1, 0, 0, 0, 0, 0, 0, 0, 1] for _ in range(5)] + [[1] * 9]


def _problem() -> PlanningProblem:
    maze = Maze.load(OPEN, name="open")
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world((3, 1)), 0.0),
                           maze.cell_to_world((3, 7)), CAR.goal_tolerance, name="open")


def test_a_solution_carries_its_length_and_duration():
    problem = _problem()
    for name in ("rrt-uniform", "ditree"):
        result = make_planner(name).plan(problem, 20.0, seed=3)
        assert result.success, name
        v = validate_solution(problem, result.actions, result.states)
        assert v.valid, v.message
        assert math.isclose(result.path_length_m, v.path_length_m, rel_tol=1e-9)
        assert math.isclose(result.path_duration_s, len(result.actions) * problem.dt)
        straight = np.linalg.norm(problem.goal - problem.start[:2]) - problem.goal_tolerance
        assert result.path_length_m >= straight - 1e-6  # no shorter than the straight line


def test_a_failure_has_no_length():
    result = make_planner("rrt-uniform").plan(_problem(), 1e-4, seed=0)
    assert not result.success
    assert math.isnan(result.path_length_m) and math.isnan(result.path_duration_s)
