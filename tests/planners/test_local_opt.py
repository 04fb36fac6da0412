"""The local optimiser of a path's actions (planners/local_opt.py): a window it shortens rejoins
the path's state within tolerance, a window that ends the path ends in the goal, the result is
never accepted unless it re-simulates valid and cheaper, and sst and ditree-sst run it."""

from __future__ import annotations

import numpy as np
import pytest

from ditree_envs.car.robot import CAR
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem
from planners import make_planner
from planners.local_opt import levenberg_marquardt, rejoin_tolerance, shorten_window

OPEN = [[1] * 9] + [[1] + [0] * 7 + [1] for _ in range(3)] + [[1] * 9]


def _car_problem(grid, name: str, start_cell, goal_cell) -> PlanningProblem:
    """The car at rest in ``start_cell`` heading +x, to the goal disc about ``goal_cell``."""
    maze = Maze.load(grid, name=name)
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world(start_cell), 0.0),
                           maze.cell_to_world(goal_cell), CAR.goal_tolerance, name=name)


@pytest.fixture(scope="module")
def corridor() -> PlanningProblem:
    return _car_problem(OPEN, "corridor", (2, 1), (2, 7))


def _slow_path(problem: PlanningProblem, steps: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Half throttle along the corridor until the goal: a path with time to spare."""
    a = np.zeros((steps, 2))
    a[:5, 0] = 5.0             # D ramps to 0.5 (5 steps at 5 /s) and stays
    states = problem.propagate(problem.start[None], a[None])[0]
    hit = np.flatnonzero(problem.goal_reached(states[1:]))
    assert len(hit) and problem.is_valid(states[:hit[0] + 2]).all()
    return a[:hit[0] + 1], states[:hit[0] + 2]


def test_a_window_driven_in_fewer_steps_rejoins_the_path_state(corridor):
    actions, states = _slow_path(corridor)
    i, j = 20, 84
    tol = rejoin_tolerance(states)
    seg = actions[i:j]
    U0 = seg[np.linspace(0, len(seg) - 1, len(seg) - 3).round().astype(int)]
    U = levenberg_marquardt(corridor, states[i], U0, states[j], tol, margin=0.01)
    assert U is not None and U.shape == (len(seg) - 3, 2)
    assert (U >= corridor.action_low).all() and (U <= corridor.action_high).all()
    end = corridor.propagate(states[i][None], U[None])[0]
    assert np.all(np.abs(end[-1] - states[j]) <= tol)
    assert corridor.is_valid(end).all()


def test_an_impossible_window_gives_none(corridor):
    """At rest the car cannot reach a state 2 m ahead in 5 steps: the loop stalls, no answer."""
    actions, states = _slow_path(corridor)
    far = states[0].copy()
    far[0] += 2.0
    tol = rejoin_tolerance(states)
    assert levenberg_marquardt(corridor, states[0], actions[:5], far, tol, margin=0.01, iters=10) is None


def test_shortening_a_slow_path_reaches_the_goal_sooner(corridor):
    actions, states = _slow_path(corridor)
    rng = np.random.default_rng(0)
    kept = 0
    for _ in range(20):
        new = shorten_window(corridor, actions, states, rng, window=64)
        if new is None:
            continue
        replay = corridor.propagate(corridor.start[None], new[None])[0]
        hit = np.flatnonzero(corridor.goal_reached(replay[1:]))
        if len(hit) and hit[0] + 1 < len(actions) and corridor.is_valid(replay[:hit[0] + 2]).all():
            actions = new[:hit[0] + 1]
            states = replay[:hit[0] + 2]
            kept += 1
    assert kept >= 3   # a path at half throttle has many steps to give


def test_sst_with_the_optimiser_keeps_exact_valid_paths(corridor):
    r = make_planner("sst", implementation="ditree", anytime=True, cost="duration_s",
                     optimise_share=0.5).plan(corridor, 2.0, 0)
    assert r.success and r.implementation.startswith("ditree SST")
    replay = corridor.propagate(corridor.start[None], r.actions[None])[0]
    np.testing.assert_allclose(replay, r.states, atol=1e-9)
    assert corridor.is_valid(replay).all() and corridor.goal_reached(replay[-1:])[0]
    assert r.extra["optimise_batches"] > 0 and r.extra["optimises_kept"] <= r.extra["optimise_batches"]
    assert "optimise_batches" not in make_planner("sst", implementation="ditree", anytime=True).plan(
        corridor, 0.5, 0).extra


def test_optimiser_settings_are_checked():
    with pytest.raises(ValueError, match="optimise_share"):
        make_planner("sst", optimise_share=1.5)
    with pytest.raises(ValueError, match="optimise_window"):
        make_planner("ditree-sst", optimise_window=1)


def test_ditree_sst_runs_the_optimiser_as_a_shortcut_move(corridor):
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    r = make_planner("ditree-sst", optimise_share=1.0).plan(corridor, 2.0, 0)
    assert r.success and r.extra["optimise_batches"] > 0
    assert r.extra["shortcut_batches"] == r.extra["follow_batches"] == 0   # every batch optimised
    replay = corridor.propagate(corridor.start[None], r.actions[None])[0]
    np.testing.assert_allclose(replay, r.states, atol=1e-9)
    assert corridor.is_valid(replay).all() and corridor.goal_reached(replay[-1:])[0]
    h = np.asarray(r.cost_history)
    assert (np.diff(h[:, 1]) < 0).all()


RING = [[1] * 7, [1, 0, 0, 0, 0, 0, 1], *[[1, 0, 1, 1, 1, 0, 1]] * 3, [1, 0, 0, 0, 0, 0, 1], [1] * 7]


def test_optimised_paths_keep_the_planners_margin():
    """Round a block, where a time-optimal path cuts the corner (without a margin the planner's
    paths here come within 6-17 cm of the wall, by seed and load): with ``margin=0.15`` the
    optimiser's kept windows never take the path inside the 15 cm (it pushes windows to 1 cm
    beyond the margin the planner plans with)."""
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    ring = _car_problem(RING, "ring", (5, 1), (1, 5))
    r = make_planner("ditree-sst", optimise_share=1.0, margin=0.15).plan(ring, 2.0, 0)
    assert r.success and r.extra["optimises_kept"] > 0
    assert ring.clearance(r.states).min() > 0.15
