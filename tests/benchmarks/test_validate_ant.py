"""The validator's replay of ant paths in the maze world (walls as MuJoCo boxes): wall contact,
agreement with the open floor, and the legs' reach against the torso disc. A few hundred MuJoCo
steps in all."""

from __future__ import annotations

import numpy as np
import pytest

import ditree_envs.ant  # noqa: F401  (sets a headless MUJOCO_GL before MuJoCo is imported)
from benchmarks.validate import (
    REPLAY_STATE_TOL,
    MazeWorldReplay,
    replay_ant_in_maze_world,
    validate_solution,
)
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium_robotics")

from ditree_envs.ant.robot import ANT, AntRobot  # noqa: E402
from ditree_envs.collision import DiscChecker  # noqa: E402

ROOM = [[1] * 5] + [[1, 0, 0, 0, 1] for _ in range(3)] + [[1] * 5]  # 3 x 3 free cells of 4 m
CORRIDOR = [[1] * 5, [1, 0, 0, 0, 1], [1] * 5]  # free y in [-2, 2]
# hip 1 (the front-left leg) swung towards +y and its ankle pushed to its lower limit, held
SWING = np.tile(np.array([0, 0, 1.0, -1.0, 0, 0, 0, 0]), (30, 1))
START_POSE_REACH_M = 4 * 0.2 * np.sqrt(2) + 0.08  # legs straight (hinges at 0) + capsule radius


class _SmallDiscAnt(AntRobot):
    """The ant with a 0.3 m torso disc: the 2-D check lets its legs reach the walls."""

    torso_radius = 0.3

    def in_collision(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        disc = DiscChecker(maze, self.torso_radius).collides(s[..., 0], s[..., 1])
        return disc | self.flipped(s) | ~np.isfinite(s).all(axis=-1)


def _ant_problem(robot: AntRobot, grid, xy, actions: np.ndarray, start=None) -> PlanningProblem:
    """A problem whose goal the open-floor path of ``actions`` enters at (about) its last step."""
    maze = Maze.load(grid, cell_size=ANT.cell_size, name="ant-test")
    start = robot.start_state(xy) if start is None else start
    end = robot.propagate(start[None], actions[None])[0, -1, :2]
    away = (end - start[:2]) / np.linalg.norm(end - start[:2])
    goal = end + (robot.goal_tolerance - 0.01) * away
    return PlanningProblem(robot, maze, start, goal, robot.goal_tolerance, name="ant-test")


def test_ant_path_clear_of_walls_is_valid_with_the_replay_line():
    problem = _ant_problem(ANT, ROOM, (0.0, 0.0), SWING)  # the centre cell: 2 m from any wall
    v = validate_solution(problem, SWING)
    assert v.valid, v.message
    assert v.steps > 20
    assert "; maze-world replay: no wall contact, max state deviation 0 from the open floor" in v.message
    # the start pose has the legs straight (ankles at 0, outside their 30-70 degree limits)
    assert f"leg reach {START_POSE_REACH_M:.3f} m (past the 1.2 m torso disc at steps 0-1)" in v.message
    replay = replay_ant_in_maze_world(problem, v.actions, v.states)
    assert replay.ok and replay.steps == v.steps and replay.max_deviation == 0.0
    assert replay.max_reach_m == pytest.approx(START_POSE_REACH_M, abs=1e-6)
    assert replay.reach_past_disc == [(0, 1)]  # the start pose, until the ankles bend (0.02 s)


def test_ant_legs_within_their_limits_stay_inside_the_disc():
    start = ANT.start_state((0.0, 0.0))
    start[7:15] = [0, 1.0, 0, -1.0, 0, -1.0, 0, 1.0]  # ankles at 57 degrees (gymnasium's init pose)
    problem = _ant_problem(ANT, ROOM, None, SWING, start=start)
    v = validate_solution(problem, SWING)
    assert v.valid, v.message
    replay = replay_ant_in_maze_world(problem, v.actions, v.states)
    assert 1.0 < replay.max_reach_m < ANT.torso_radius and replay.reach_past_disc == []
    assert "past the" not in v.message and f"leg reach {replay.max_reach_m:.3f} m" in v.message


def test_ant_leg_touching_a_wall_is_invalid():
    robot = _SmallDiscAnt()
    problem = _ant_problem(robot, CORRIDOR, (0.0, 1.0), SWING)  # torso 1 m from the north wall
    sim = robot.propagate(problem.start[None], SWING[None])[0]
    assert problem.is_valid(sim).all() and problem.goal_reached(sim).any()  # the 2-D check passes
    v = validate_solution(problem, SWING)
    assert not v.valid
    assert v.message.startswith("maze-world replay: wall contact at step"), v.message
    assert "ant geom 'left_ankle_geom' and wall geom 'block_0_2'" in v.message
    replay = replay_ant_in_maze_world(problem, SWING)
    assert replay.contact_step is not None and 0 < replay.contact_step < 10 and not replay.ok
    assert replay.contact_dist_m <= 0.02 + 1e-9  # within MuJoCo's margins (0.01 m per geom)
    assert len(v.actions) == replay.contact_step
    # farther from the wall the same swing touches nothing
    far = _ant_problem(robot, CORRIDOR, (0.0, 0.2), SWING)
    assert validate_solution(far, SWING).valid


def test_ant_replay_reports_states_that_differ_from_the_open_floor():
    problem = _ant_problem(ANT, ROOM, (0.0, 0.0), SWING[:10])
    open_floor = ANT.propagate(problem.start[None], SWING[None, :10])[0]
    assert replay_ant_in_maze_world(problem, SWING[:10], open_floor).ok
    off = open_floor.copy()
    off[6, 20] += 10 * REPLAY_STATE_TOL  # a hinge velocity
    replay = replay_ant_in_maze_world(problem, SWING[:10], off)
    assert not replay.ok and replay.contact_step is None
    assert replay.max_deviation == pytest.approx(10 * REPLAY_STATE_TOL, rel=1e-3)
    assert "no wall contact, but max state deviation" in replay.message


def test_replay_message_lists_where_a_leg_passes_the_disc():
    def message(runs) -> str:
        return MazeWorldReplay(90, None, None, float("nan"), 0.0, 1.23, runs, 1.2).message

    assert message([]).endswith("leg reach 1.230 m")
    runs = [(0, 1), (50, 50), (70, 72)]
    assert message(runs).endswith("(past the 1.2 m torso disc at steps 0-1, 50, 70-72)")
    assert message([(5, 5)]).endswith("at step 5)")
    assert message([(t, t) for t in range(0, 12, 2)]).endswith("at steps 0, 2, 4, 6 and 2 more)")
