"""The car: dynamics regression, limits, CasADi/numpy agreement, collision against brute force."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ditree_envs.car import dynamics
from ditree_envs.car.robot import CAR, DISC_OFFSET, DISC_RADIUS
from ditree_envs.collision import DiscChecker
from ditree_envs.maze import Maze

# FACTS.md §2: three steps of u = (10, 2) from x=-4.5, y=3, psi=270 deg, rest 0.
REGRESSION = np.array([
    [-4.5, 3.0, 4.712389, 0.0, 0.2, 0.04],
    [-4.5, 3.0, 4.712389, 0.0260413, 0.4, 0.08],
    [-4.49997917, 2.99947959, 4.71303482, 0.07718681, 0.6, 0.12],
])


def _regression_run() -> np.ndarray:
    s0 = np.array([[-4.5, 3.0, 4.712389, 0.0, 0.0, 0.0]])
    return dynamics.propagate(s0, np.tile([10.0, 2.0], (1, 3, 1)))[0, 1:]


def test_regression_vector_matches_facts():
    out = _regression_run()
    # FACTS prints 7-9 significant digits; every printed digit must agree.
    np.testing.assert_allclose(out, REGRESSION, rtol=0, atol=5e-8)


def test_regression_vector_to_1e9_against_hand_computation():
    # Step by step with plain floats, following the equations of FACTS.md §2 literally.
    import math
    m, c1, c2, cm1, cm2, cr0, cr2, dt = 0.043, 0.5, 15.5, 0.28, 0.05, 0.011, 0.006, 0.02
    x, y, psi, v, D, d = -4.5, 3.0, 4.712389, 0.0, 0.0, 0.0
    rows = []
    for _ in range(3):
        fx = (cm1 - cm2 * v) * D - cr2 * v * v - cr0 * math.tanh(5 * v)
        x, y, psi, v, D, d = (x + dt * v * math.cos(psi + c1 * d), y + dt * v * math.sin(psi + c1 * d),
                              psi + dt * c2 * v * d, v + dt * fx / m * math.cos(c1 * d), D + dt * 10,
                              d + dt * 2)
        rows.append([x, y, psi, v, D, d])
    np.testing.assert_allclose(_regression_run(), np.array(rows), rtol=0, atol=1e-9)


def test_casadi_model_agrees_with_numpy():
    model = dynamics.casadi_model()
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(-5, 5, 50), rng.uniform(-5, 5, 50), rng.uniform(-7, 7, 50),
                              rng.uniform(0, 4, 50), rng.uniform(-1, 1, 50), rng.uniform(-0.4, 0.4, 50)])
    actions = rng.uniform(-12, 12, (50, 1, 2))
    ours = dynamics.propagate(states, actions)[:, 1]
    theirs = np.array([np.array(model.step(s, a[0])).ravel() for s, a in zip(states, actions)])
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)
    scalar = np.array([dynamics.step_scalar(s, *a[0]) for s, a in zip(states, actions)])
    np.testing.assert_allclose(ours, scalar, rtol=0, atol=1e-12)


def test_limits_are_enforced():
    s0 = np.zeros((1, 6))
    out = dynamics.propagate(s0, np.tile([100.0, 100.0], (1, 200, 1)))[0]
    assert out[:, 4].max() <= 1.0 and out[:, 5].max() <= 0.4
    out = dynamics.propagate(s0, np.tile([-100.0, -100.0], (1, 200, 1)))[0]
    assert out[:, 4].min() >= -1.0 and out[:, 5].min() >= -0.4 and out[:, 3].min() >= 0.0
    # the action clip: one step of u_D = 100 equals one step of u_D = 10
    a = dynamics.propagate(s0, np.array([[[100.0, 0.0]]]))
    b = dynamics.propagate(s0, np.array([[[10.0, 0.0]]]))
    np.testing.assert_array_equal(a, b)


def test_propagate_rejects_bad_shapes_and_nan():
    with pytest.raises(ValueError, match=r"states must have shape"):
        dynamics.propagate(np.zeros(6), np.zeros((1, 3, 2)))
    with pytest.raises(ValueError, match=r"actions must have shape"):
        dynamics.propagate(np.zeros((1, 6)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="batch sizes differ"):
        dynamics.propagate(np.zeros((2, 6)), np.zeros((3, 4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        dynamics.propagate(np.zeros((1, 6)), np.full((1, 2, 2), np.nan))


def test_batched_equals_one_by_one():
    rng = np.random.default_rng(1)
    s = np.column_stack([rng.normal(size=(8, 2)), rng.uniform(-3, 3, 8), rng.uniform(0, 3, 8),
                         np.zeros(8), np.zeros(8)])
    a = rng.uniform(-10, 10, (8, 30, 2)) * [1, 0.2]
    batched = dynamics.propagate(s, a)
    for i in range(8):
        np.testing.assert_array_equal(batched[i], dynamics.propagate(s[i:i + 1], a[i:i + 1])[0])


# --- collision ------------------------------------------------------------------------------
MAP = [
    [1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 1],
    [1, 0, 1, 0, 0, 1],
    [1, 0, 0, 0, 1, 1],
    [1, 1, 1, 1, 1, 1],
]


def _brute_force_disc(maze: Maze, x: float, y: float, r: float) -> bool:
    """Dense sampling of the disc's area (and its rim); any sample in a wall or outside = hit."""
    ang = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    rad = np.linspace(0, r, 25)[1:] * (1 - 1e-9)
    px = x + np.outer(rad, np.cos(ang)).ravel()
    py = y + np.outer(rad, np.sin(ang)).ravel()
    pts = np.column_stack([np.append(px, x), np.append(py, y)])
    return bool(maze.occupied(pts).any())


@settings(max_examples=300, deadline=None)
@given(x=st.floats(-3.2, 3.2), y=st.floats(-2.7, 2.7), psi=st.floats(-np.pi, np.pi))
def test_car_collision_matches_brute_force(x, y, psi):
    maze = Maze.load(MAP)
    got = bool(CAR.in_collision(maze, np.array([[x, y, psi, 0, 0, 0]]))[0])
    c, s = np.cos(psi) * DISC_OFFSET, np.sin(psi) * DISC_OFFSET
    ref = (_brute_force_disc(maze, x + c, y + s, DISC_RADIUS)
           or _brute_force_disc(maze, x - c, y - s, DISC_RADIUS))
    if got != ref:
        # the sampled disc can miss a wall the exact test sees only within the sampling gap
        gap = DISC_RADIUS * (1 - np.cos(np.pi / 180)) + DISC_RADIUS / 24 + 1e-6
        chk = DiscChecker(maze, DISC_RADIUS)
        clear = min(chk.clearance(x + c, y + s), chk.clearance(x - c, y - s))
        assert abs(clear) < gap, (got, ref, clear)
    assert got == bool(CAR.collides_scalar(maze, x, y, psi))


def test_collision_on_constructed_states():
    maze = Maze.load(MAP)
    centre = maze.cell_to_world((1, 1))
    assert not CAR.in_collision(maze, np.array([[*centre, 0, 0, 0, 0]]))[0]
    # nose 0.175 m ahead: the wall to the west is 0.5 m away -> pushing the car 0.33 m west hits it
    assert CAR.in_collision(maze, np.array([[centre[0] - 0.33, centre[1], np.pi, 0, 0, 0]]))[0]
    assert not CAR.in_collision(maze, np.array([[centre[0] - 0.32, centre[1], np.pi, 0, 0, 0]]))[0]
    # outside the map is a collision
    assert CAR.in_collision(maze, np.array([[50.0, 0, 0, 0, 0, 0]]))[0]
    assert CAR.in_collision(maze, np.array([[np.nan, 0, 0, 0, 0, 0]]))[0]


def test_disc_radius_must_fit_cell():
    with pytest.raises(ValueError, match="radius"):
        DiscChecker(Maze.load(MAP), 0.6)


def test_local_map_is_in_the_car_frame():
    maze = Maze.load(MAP)
    centre = maze.cell_to_world((1, 1))
    east = CAR.local_map(maze, np.array([[*centre, 0.0, 0, 0, 0]]))[0]
    north = CAR.local_map(maze, np.array([[*centre, np.pi / 2, 0, 0, 0]]))[0]
    # Facing east the wall is behind (west: low column index); facing north it is on the left
    # (west = the car's left = high row index).
    assert east.shape == (20, 20)
    assert east[10, 0] == 1 and east[10, 12] == 0
    assert north[19, 10] == 1 and north[10, 10] == 0


def test_compiled_kernels_match_numpy_references():
    rng = np.random.default_rng(2)
    s = np.column_stack([rng.uniform(-3, 3, (64, 2)), rng.uniform(-6, 6, 64), rng.uniform(0, 4, 64),
                         rng.uniform(-1, 1, 64), rng.uniform(-0.4, 0.4, 64)])
    a = rng.uniform(-12, 12, (64, 50, 2))
    np.testing.assert_allclose(dynamics.propagate(s, a), dynamics.propagate_numpy(s, a), rtol=0, atol=1e-9)
    maze = Maze.load(MAP)
    chk = DiscChecker(maze, DISC_RADIUS)
    pts = rng.uniform(-3.5, 3.5, (20000, 2))
    px, py = pts[:, 0], pts[:, 1]
    np.testing.assert_array_equal(chk.collides(px, py), chk.collides_numpy(px, py))
    assert chk.collides(np.float64(0.0), np.float64(0.0)).shape == ()
