"""The solution validator: each check on a path that only that check can reject."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.validate import POSITION_TOL_M, validate_solution
from ditree_envs.car.robot import CAR
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem

OPEN = ["1" * 12] + ["1" + "0" * 10 + "1"] * 3 + ["1" * 12]
# the same room with a wall across it at column 5: the straight line from start to goal crosses it
WALLED = [row[:5] + "1" + row[6:] for row in OPEN]


def _car_problem(rows: list[str]) -> PlanningProblem:
    maze = Maze.load([[int(c) for c in row] for row in rows], name="room")
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world((2, 1))),
                           maze.cell_to_world((2, 9)), CAR.goal_tolerance, name="room")


def _straight(problem: PlanningProblem) -> tuple[np.ndarray, np.ndarray]:
    """Full throttle, wheels straight, up to the first goal state (walls are not simulated)."""
    actions = np.tile([10.0, 0.0], (400, 1))
    states = problem.propagate(problem.start[None], actions[None])[0]
    k = int(np.argmax(problem.goal_reached(states)))
    assert k > 0, "the straight path never reached the goal"
    return states[: k + 1], actions[:k]


@pytest.fixture(scope="module")
def open_room() -> PlanningProblem:
    return _car_problem(OPEN)


def test_a_path_through_a_wall_that_reaches_the_goal_is_a_collision(open_room):
    walled = _car_problem(WALLED)
    states, actions = _straight(walled)
    assert validate_solution(open_room, actions, states).valid  # the same path, the wall removed
    assert walled.goal_reached(states[-1:])[0]  # so only the collision check can reject it
    v = validate_solution(walled, actions, states)
    assert not v.valid
    assert v.message.startswith("collision at step"), v.message
    j = int(v.message.split()[3])
    assert not walled.is_valid(states[j:j + 1])[0] and walled.is_valid(states[:j]).all()
    assert len(v.states) == j + 1 and len(v.actions) == j


def test_claimed_states_that_disagree_with_the_resimulation(open_room):
    states, actions = _straight(open_room)
    assert validate_solution(open_room, actions, states).valid
    lie = states.copy()
    lie[40:, 1] += 2 * POSITION_TOL_M  # the actions still reach the goal: only the claim is wrong
    v = validate_solution(open_room, actions, lie)
    assert not v.valid
    assert "disagree with the re-simulation" in v.message and "at step 40" in v.message, v.message
    within = states.copy()
    within[40:, 1] += 0.5 * POSITION_TOL_M
    assert validate_solution(open_room, actions, within).valid
    wrong_length = validate_solution(open_room, actions, states[:-1])
    assert not wrong_length.valid and "state path has shape" in wrong_length.message


def test_an_action_out_of_bounds(open_room):
    states, actions = _straight(open_room)
    high = actions.copy()
    high[3, 0] = 10.01  # throttle rate 0.05 % of the range past its bound of 10
    sim = open_room.propagate(open_room.start[None], high[None])[0]
    assert open_room.goal_reached(sim).any() and open_room.is_valid(sim).all()  # reaches the goal
    v = validate_solution(open_room, high)
    assert not v.valid
    assert "action 3 component 0 = 10.01 is outside the bounds [-10, 10]" in v.message, v.message
    low = actions.copy()
    low[7, 1] = -2.001
    assert "action 7 component 1" in validate_solution(open_room, low).message
    rounded = actions.copy()
    rounded[3, 0] = np.float32(10.0) * (1 + 1e-7)  # float32 round-off is not a violation
    assert validate_solution(open_room, rounded).valid


def test_a_tampered_path_that_misses_the_goal(open_room):
    states, actions = _straight(open_room)
    short = validate_solution(open_room, actions[:-20], states[:-20])
    assert not short.valid and short.message.startswith("the path does not reach the goal")
    assert "collides" not in short.message
    nan = actions.copy()
    nan[5, 0] = np.nan
    assert validate_solution(open_room, nan).message == "action 5 is not finite"
    assert "shape" in validate_solution(open_room, actions[:, :1]).message
    assert not validate_solution(open_room, np.zeros((0, 2))).valid
