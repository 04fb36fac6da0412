"""CarMaze envs: Gymnasium conformance, determinism, clone-state, planning problem, bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ditree_envs
from ditree_envs import MapError, Maze, car_env_ids

# Warnings check_env may raise that are expected for this env family, and why.
ALLOWED_WARNINGS = (
    # the actions are physical rates (u_D in [-10, 10], u_delta in [-2, 2]), deliberately unnormalised
    "we recommend using a symmetric and normalized space",
)


@pytest.mark.parametrize("env_id", car_env_ids())
def test_check_env_on_every_id(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ALLOWED_WARNINGS)]
    assert not unexpected, unexpected
    env.close()


def test_namespaced_make_and_warehouse():
    env = gym.make("ditree_envs:CarMaze-Race-v0")
    obs, info = env.reset(seed=0)
    assert set(obs) == {"state", "goal", "local_map"} and obs["local_map"].shape == (20, 20)
    assert "success" in info
    env2 = gym.make("CarMaze-Warehouse1-v0")
    obs, _ = env2.reset(seed=0)
    np.testing.assert_allclose(obs["state"][:2], [-7.5, -7.5])  # boxes (17, 2) on a 20x20 map
    np.testing.assert_allclose(obs["state"][2], np.radians(45))


def _rollout(env, actions):
    out = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs["state"])
        if term or trunc:
            break
    return np.array(out)


def test_two_copies_are_deterministic():
    rng = np.random.default_rng(0)
    actions = rng.uniform([-10, -2], [10, 2], (150, 2)).astype(np.float32)
    a, b = gym.make("CarMaze-Train-v0"), gym.make("CarMaze-Train-v0")
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    np.testing.assert_array_equal(oa["state"], ob["state"])
    np.testing.assert_array_equal(_rollout(a, actions), _rollout(b, actions))


def test_reset_options_name_the_problem():
    env = gym.make("CarMaze-Train-v0")
    obs, _ = env.reset(seed=0, options={"start_cell": (1, 1), "start_heading_deg": 90, "goal_cell": (7, 10)})
    maze = env.unwrapped.maze
    np.testing.assert_allclose(obs["state"][:3], [*maze.cell_to_world((1, 1)), np.pi / 2])
    p = env.unwrapped.planning_problem()
    np.testing.assert_allclose(p.goal, maze.cell_to_world((7, 10)))
    # random starts differ with the seed, and are always free
    starts = {tuple(env.reset(seed=s)[0]["state"][:2]) for s in range(10)}
    assert len(starts) > 3


def test_clone_state_round_trip():
    env = gym.make("CarMaze-ValLarge-v0")
    env.reset(seed=0)
    u = env.unwrapped
    for _ in range(20):
        env.step(np.array([5.0, 0.5], np.float32))
    saved = u.get_state()
    first = _rollout(env, [np.array([3.0, -1.0], np.float32)] * 30)
    u.set_state(saved)
    second = _rollout(env, [np.array([3.0, -1.0], np.float32)] * 30)
    np.testing.assert_array_equal(first, second)


def test_planning_problem_agrees_with_the_env():
    env = gym.make("CarMaze-ValSmall-v0")
    env.reset(seed=0)
    p = env.unwrapped.planning_problem()
    rng = np.random.default_rng(5)
    acts = rng.uniform([0, -2], [10, 2], (40, 2))
    traj = p.propagate(p.start[None], acts[None])[0]
    states = _rollout(env, acts.astype(np.float64))
    np.testing.assert_allclose(states, traj[1:len(states) + 1], atol=1e-6)  # env actions are float32
    assert p.is_valid(traj[:1]).all()
    assert p.sample_states(rng, 5).shape == (5, 6)
    assert p.local_map(traj[:3]).shape == (3, 20, 20)


def test_goal_terminates_with_success():
    env = gym.make("CarMaze-v0", maze_map=[[1] * 5, [1, 0, 0, 0, 1], [1] * 5], start_cell=(1, 1),
                   start_heading_deg=0, goal_cell=(1, 3))
    env.reset(seed=0)
    for _ in range(300):
        obs, r, term, trunc, info = env.step(np.array([3.0, 0.0], np.float32))
        if term:
            break
    assert term and info["success"] and r == 1.0 and not info["collision"]


def test_collision_terminates():
    env = gym.make("CarMaze-v0", maze_map=[[1] * 5, [1, 0, 0, 0, 1], [1] * 5], start_cell=(1, 1),
                   start_heading_deg=180, goal_cell=(1, 3))
    env.reset(seed=0)
    for _ in range(300):
        obs, r, term, trunc, info = env.step(np.array([5.0, 0.0], np.float32))
        if term:
            break
    assert term and info["collision"] and not info["success"] and r == -1.0


def test_render_rgb_array():
    env = gym.make("CarMaze-Race-v0", render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.shape[0] == 7 * 40 and img.shape[1] == 13 * 40


# --- bad input ------------------------------------------------------------------------------
def test_unknown_id_and_scenario():
    with pytest.raises(gym.error.Error):
        gym.make("CarMaze-Nowhere-v0")
    with pytest.raises(KeyError, match="unknown scenario"):
        ditree_envs.get_scenario("Nowhere")


@pytest.mark.parametrize("grid,msg", [
    ([[1, 1, 1], [1, 0], [1, 1, 1]], "ragged"),
    ([[1, 1, 1], [1, 2, 1], [1, 1, 1]], "only 0"),
    ([[1, 1, 1], [1, 0, 0], [1, 1, 1]], "open border"),
    ([[1, 1], [1, 1]], "at least 3"),
    ([[1, 1, 1], [1, "x", 1], [1, 1, 1]], "only 0"),
])
def test_malformed_maps(grid, msg):
    with pytest.raises(MapError, match=msg):
        Maze.load(grid)
    with pytest.raises(MapError, match=msg):
        gym.make("CarMaze-v0", maze_map=grid, start_cell=(1, 1), goal_cell=(1, 1))


def test_map_files(tmp_path):
    f = tmp_path / "mine.csv"
    f.write_text("1,1,1,1\r\n1,0,0,1\r\n1,1,1,1\r\n")
    assert Maze.load(f).shape == (3, 4)
    with pytest.raises(MapError, match="not found"):
        Maze.load(tmp_path / "missing.csv")
    (tmp_path / "empty.csv").write_text("\n")
    with pytest.raises(MapError, match="empty"):
        Maze.load(tmp_path / "empty.csv")


def test_start_or_goal_in_a_wall():
    with pytest.raises(MapError, match="start cell .* wall"):
        gym.make("CarMaze-v0", maze_map="val_maze_7", start_cell=(0, 0), goal_cell=(1, 1))
    with pytest.raises(MapError, match="goal cell .* outside"):
        gym.make("CarMaze-v0", maze_map="val_maze_7", start_cell=(1, 1), goal_cell=(10, 1))
    env = gym.make("CarMaze-Train-v0")
    with pytest.raises(MapError, match="goal cell .* wall"):
        env.reset(options={"start_cell": (1, 1), "goal_cell": (0, 0)})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"start": (1, 1)})


def test_bad_actions():
    env = gym.make("CarMaze-Race-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="state must be"):
        env.unwrapped.set_state(np.zeros(4))


def test_scenario_table():
    from ditree_envs import TEST_ORDER, scenario_split
    test = scenario_split("test")
    assert [s.name for s in test] == TEST_ORDER and len(test) == 15
    for sc in test + scenario_split("validation"):
        sc.maze()  # start and goal free
    assert {s.name for s in scenario_split("validation", robot="ant")} == {"ValSmall", "ValLarge", "ValXL"}
