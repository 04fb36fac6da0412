"""AntMaze envs and the ant robot: Gymnasium conformance, determinism, clone-state, collision and
flip detection, planning problem, local map, rendering and bad input. Kept short: one MuJoCo env
step costs about 0.3-0.5 ms here."""

from __future__ import annotations

import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ditree_envs
import ditree_envs.ant  # noqa: F401  (sets a headless MUJOCO_GL before MuJoCo is imported)
from ditree_envs import MapError, Maze, get_scenario
from ditree_envs.registration import ant_env_ids

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium_robotics")

from ditree_envs.ant.env import AntMazeEnv  # noqa: E402
from ditree_envs.ant.robot import ANT, AntRobot, state_from_obs  # noqa: E402

# Warnings check_env raises that are expected for this env family, and why.
ALLOWED_WARNINGS = (
    # MuJoCo positions and velocities are unbounded (gymnasium-robotics declares the same spaces)
    "observation space maximum value is infinity",
    "observation space minimum value is -infinity",
)

CORRIDOR = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]  # three free cells in a row


def _gentle(rng, n):
    """Small random torques: full-range random torques flip the ant within a few seconds."""
    return rng.uniform(-0.3, 0.3, (n, 8))


def _rollout(env, actions):
    out = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(state_from_obs(obs))
        if term or trunc:
            break
    return np.array(out)


@pytest.mark.parametrize("env_id", ant_env_ids())
def test_check_env_on_every_id(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ALLOWED_WARNINGS)]
    assert not unexpected, unexpected
    assert env.spec.max_episode_steps == 1000
    env.close()


def test_import_does_not_load_mujoco():
    code = ("import sys, ditree_envs; "
            "assert 'mujoco' not in sys.modules and 'gymnasium_robotics' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_exact_start_and_goal_on_gymnasium_robotics_cells():
    env = gym.make("ditree_envs:AntMaze-Warehouse1-v0")
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    sc = get_scenario("Warehouse1", robot="ant")
    assert set(obs) == {"observation", "achieved_goal", "desired_goal", "local_map"}
    assert obs["observation"].shape == (27,) and obs["local_map"].shape == (16, 16)
    gr = u._inner.maze
    np.testing.assert_array_equal(obs["achieved_goal"], gr.cell_rowcol_to_xy(np.array(sc.start_cell)))
    np.testing.assert_array_equal(obs["desired_goal"], gr.cell_rowcol_to_xy(np.array(sc.goal_cell)))
    np.testing.assert_array_equal(obs["achieved_goal"], u.maze.cell_to_world(sc.start_cell))
    np.testing.assert_array_equal(state_from_obs(obs), ANT.start_state(u.maze.cell_to_world(sc.start_cell)))
    assert info["success"] is False and info["distance_to_goal"] > 10
    # the same layout as gymnasium-robotics: achieved_goal + observation == qpos + qvel
    np.testing.assert_array_equal(state_from_obs(obs), np.concatenate([u.data.qpos, u.data.qvel]))


def test_reset_options_and_random_cells():
    env = gym.make("AntMaze-Train-v0")
    obs, _ = env.reset(seed=0, options={"start_cell": (1, 1), "start_heading_deg": 90, "goal_cell": (7, 10)})
    u = env.unwrapped
    np.testing.assert_allclose(ANT.heading(state_from_obs(obs)), np.pi / 2)
    p = u.planning_problem()
    np.testing.assert_array_equal(p.goal, u.maze.cell_to_world((7, 10)))
    assert p.meta["start_cell"] == (1, 1) and p.goal_tolerance == 1.8
    starts = {tuple(env.reset(seed=s)[0]["achieved_goal"]) for s in range(8)}
    assert len(starts) > 3


def test_two_copies_are_deterministic():
    actions = _gentle(np.random.default_rng(0), 20).astype(np.float32)
    a, b = gym.make("AntMaze-Huge2-v0"), gym.make("AntMaze-Huge2-v0")
    a.reset(seed=3)
    b.reset(seed=3)
    np.testing.assert_array_equal(_rollout(a, actions), _rollout(b, actions))


def test_clone_state_round_trip():
    env = gym.make("AntMaze-ValLarge-v0")
    env.reset(seed=0)
    u = env.unwrapped
    rng = np.random.default_rng(1)
    _rollout(env, _gentle(rng, 10))
    saved = u.get_state()
    assert saved.shape == (150,)  # mjSTATE_INTEGRATION, warm-start included
    acts = _gentle(rng, 15)
    first = _rollout(env, acts)
    u.set_state(saved)
    np.testing.assert_array_equal(u.get_state(), saved)
    second = _rollout(env, acts)
    np.testing.assert_array_equal(first, second)


def test_planning_problem_replays_the_env_bit_for_bit():
    env = gym.make("AntMaze-Race-v0")
    env.reset(seed=0)
    u = env.unwrapped
    acts = _gentle(np.random.default_rng(2), 20)
    states = _rollout(env, acts)
    for wall_contacts in (False, True):
        p = u.planning_problem(wall_contacts=wall_contacts)
        assert p.robot.wall_contacts is wall_contacts
        traj = p.propagate(p.start[None], acts[None])[0]
        np.testing.assert_array_equal(traj[1:len(states) + 1], states)
    # a 29-D set_state starts the env where propagate starts
    u.set_state(traj[5])
    np.testing.assert_array_equal(_rollout(env, acts[5:10]),
                                  p.propagate(traj[5][None], acts[None, 5:10])[0, 1:])


def test_a_path_built_edge_by_edge_replays_in_one_go():
    """Without the solver warm start the dynamics are Markov in the 29-D state: splitting a rollout
    anywhere (as a tree does, edge by edge) gives the states of one rollout bit for bit, and the
    env executing the sequence passes through the same states."""
    env = gym.make("AntMaze-Race-v0")
    env.reset(seed=0)
    p = env.unwrapped.planning_problem()
    acts = np.random.default_rng(5).uniform(-1, 1, (60, 8))
    whole = p.propagate(p.start[None], acts[None])[0]
    s, pieces = p.start, [p.start[None]]
    for a, b in ((0, 7), (7, 8), (8, 31), (31, 60)):
        part = p.propagate(s[None], acts[None, a:b])[0]
        pieces.append(part[1:])
        s = part[-1]
    np.testing.assert_array_equal(np.concatenate(pieces), whole)
    executed = _rollout(env, acts)  # up to the env's own termination, if any
    assert len(executed) >= 10
    np.testing.assert_array_equal(executed, whole[1:len(executed) + 1])


def test_open_floor_and_maze_world_agree_on_valid_prefixes():
    maze = get_scenario("XL1", robot="ant").maze(4.0)
    walls = AntRobot(maze)
    rng = np.random.default_rng(3)
    free = maze.free_cells()
    cells = free[rng.integers(len(free), size=12)]
    starts = np.stack([ANT.start_state(xy) for xy in maze.cell_to_world(cells)])
    acts = rng.uniform(-1, 1, (12, 60, 8))
    a, b = ANT.propagate(starts, acts), walls.propagate(starts, acts)
    invalid = ANT.in_collision(maze, a)
    diverged = 0
    for i in range(len(starts)):
        differs = np.flatnonzero(np.any(a[i] != b[i], axis=1))
        if len(differs):
            diverged += 1
            assert invalid[i, :differs[0] + 1].any(), f"trajectory {i} diverges while valid"
    valid = ~invalid.any(axis=1)
    assert diverged >= 2 and valid.sum() >= 2  # both halves of the claim are exercised (4 and 2)
    assert np.array_equal(a[valid], b[valid])


def test_propagate_is_stateless_and_batched():
    rng = np.random.default_rng(4)
    starts = ANT.sample_states(rng, np.zeros((3, 2)))
    acts = rng.uniform(-1, 1, (3, 6, 8))
    full = ANT.propagate(starts, acts)
    assert full.shape == (3, 7, 29)
    np.testing.assert_array_equal(full[:, 0], starts)
    single = np.concatenate([ANT.propagate(starts[i:i + 1], acts[i:i + 1]) for i in (2, 0, 1)])
    np.testing.assert_array_equal(single, full[[2, 0, 1]])
    np.testing.assert_array_equal(ANT.propagate(starts, acts), full)
    np.testing.assert_array_equal(ANT.propagate(starts, np.clip(acts * 3, -1, 1)),
                                  ANT.propagate(starts, acts * 3))  # MuJoCo clamps to [-1, 1]
    assert ANT.propagate(starts, np.zeros((3, 0, 8))).shape == (3, 1, 29)
    copy = pickle.loads(pickle.dumps(AntRobot(nthread=0)))
    np.testing.assert_array_equal(copy.propagate(starts, acts), full)


def test_diverging_simulation_becomes_invalid(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its instability warning to ./MUJOCO_LOG.TXT
    s = ANT.start_state((0.0, 0.0))
    s[15:] = 1e6
    out = ANT.propagate(s[None], np.zeros((1, 3, 8)))[0]
    assert np.isnan(out[1:]).all()
    maze = Maze.load(CORRIDOR, cell_size=4.0)
    assert ANT.in_collision(maze, out[1:]).all()


def _at(xy, quat=(1.0, 0.0, 0.0, 0.0)):
    s = ANT.start_state(xy)
    s[3:7] = quat
    return s


def test_torso_disc_collision_on_constructed_states():
    maze = Maze.load(CORRIDOR, cell_size=4.0)  # free x in [-6, 6], y in [-2, 2]
    cases = {
        (0.0, 0.0): False,     # cell centre, 2 m from the walls
        (0.0, 0.79): False,    # 1.21 m from the north wall
        (0.0, 0.81): True,     # 1.19 m
        (-4.79, 0.0): False,   # 1.21 m from the west wall
        (-4.81, 0.0): True,
        (-4.7, -0.7): False,   # 1.3 m from the west and the south wall
        (20.0, 0.0): True,     # outside the map
    }
    states = np.stack([_at(xy) for xy in cases])
    np.testing.assert_array_equal(ANT.in_collision(maze, states), list(cases.values()))
    clear = ANT.clearance(maze, states[:2])
    np.testing.assert_allclose(clear, [0.8, 0.01], atol=1e-9)
    # the same answer for any leading shape
    assert ANT.in_collision(maze, states.reshape(7, 1, 29)).shape == (7, 1)


def test_flip_detection_on_constructed_states():
    maze = Maze.load(CORRIDOR, cell_size=4.0)

    def about_x(deg):
        h = np.radians(deg) / 2
        return (np.cos(h), np.sin(h), 0.0, 0.0)

    def about_z(deg):
        h = np.radians(deg) / 2
        return (np.cos(h), 0.0, 0.0, np.sin(h))

    quats = [about_x(0), about_x(80), about_x(100), about_x(180), about_z(170),
             tuple(3.0 * np.array(about_x(100)))]  # not normalised: still flipped
    states = np.stack([_at((0.0, 0.0), q) for q in quats])
    np.testing.assert_array_equal(ANT.flipped(states), [False, False, True, True, False, True])
    np.testing.assert_array_equal(ANT.in_collision(maze, states), [False, False, True, True, False, True])
    bad = _at((0.0, 0.0))
    bad[20] = np.nan
    assert ANT.in_collision(maze, bad[None])[0]


def test_goal_and_collision_end_the_episode():
    env = gym.make("AntMaze-v0", maze_map=CORRIDOR, start_cell=(1, 1), goal_cell=(1, 3))
    env.reset(seed=0)
    u = env.unwrapped
    goal = u.planning_problem().goal
    p = u.planning_problem()
    near, far = _at(goal + [-1.7, 0.0]), _at(goal + [-1.9, 0.0])
    np.testing.assert_array_equal(p.goal_reached(np.stack([near, far])), [True, False])
    u.set_state(near)
    obs, r, term, trunc, info = env.step(np.zeros(8, np.float32))
    assert term and r == 1.0 and info["success"] and not info["collision"]
    with pytest.raises(RuntimeError):
        env.step(np.zeros(8, np.float32))
    env.reset(seed=0)
    u.set_state(_at((0.0, 0.0), (0.0, 1.0, 0.0, 0.0)))  # upside down
    obs, r, term, trunc, info = env.step(np.zeros(8, np.float32))
    assert term and r == -1.0 and info["collision"] and info["flipped"] and not info["success"]


def test_local_map_is_world_aligned_at_one_metre():
    maze = get_scenario("Warehouse2", robot="ant").maze(4.0)
    rng = np.random.default_rng(5)
    xy = maze.cell_to_world(maze.free_cells()[:4]) + rng.uniform(-1, 1, (4, 2))
    states = ANT.sample_states(rng, xy)
    crops = ANT.local_map(maze, states)
    assert crops.shape == (4, 16, 16) and crops.dtype == np.float32
    xs = np.arange(16) - 7.5  # sample centres, 1 m apart: a 16 m window
    for k in range(4):
        for i in (0, 5, 15):
            for j in (0, 9, 15):  # row i = world +y offset xs[i], column j = world +x offset xs[j]
                # outside the map the crop repeats the border, which is wall, as occupied() says
                assert crops[k, i, j] == float(maze.occupied(xy[k] + [xs[j], xs[i]]))
    # heading does not rotate the ant's map
    turned = states.copy()
    turned[:, 3:7] = [np.cos(0.6), 0, 0, np.sin(0.6)]
    np.testing.assert_array_equal(ANT.local_map(maze, turned), crops)


def test_sample_states_are_upright_and_within_joint_limits():
    rng = np.random.default_rng(6)
    maze = get_scenario("Large1", robot="ant").maze(4.0)
    xy = maze.cell_to_world(maze.free_cells())
    s = ANT.sample_states(rng, xy)
    assert s.shape == (len(xy), 29)
    np.testing.assert_array_equal(s[:, :2], xy)
    lo, hi = ANT.joint_ranges().T
    assert (s[:, 7:15] >= lo).all() and (s[:, 7:15] <= hi).all()
    assert not ANT.in_collision(maze, s).any()
    p = gym.make("AntMaze-Large1-v0").unwrapped
    p.reset(seed=0)
    prob = p.planning_problem()
    assert prob.sample_states(rng, 5).shape == (5, 29)
    assert prob.local_map(s[:3]).shape == (3, 16, 16)


def test_render_modes():
    env = gym.make("AntMaze-Race-v0", render_mode="top_down")
    env.reset(seed=0)
    img = env.render()
    maze = env.unwrapped.maze
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert abs(img.shape[0] / img.shape[1] - maze.shape[0] / maze.shape[1]) < 0.02
    env = gym.make("AntMaze-Race-v0", render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    with warnings.catch_warnings(record=True) as caught:  # falls back to top_down without OpenGL
        warnings.simplefilter("always")
        img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3
    fallback = [w for w in caught if "drawing the top-down view without OpenGL" in str(w.message)]
    if fallback:  # no usable OpenGL here: one warning, and the drawing instead
        assert len(fallback) == 1
        np.testing.assert_array_equal(img, env.unwrapped.render_top_down())
    else:
        assert img.shape == (120, 160, 3) and img.std() > 5
    env.close()


def test_bad_input_errors():
    with pytest.raises(ValueError, match="either scenario or maze_map"):
        gym.make("AntMaze-v0", scenario="Race", maze_map=CORRIDOR)
    with pytest.raises(KeyError):
        gym.make("AntMaze-v0", scenario="NoSuchScenario")
    with pytest.raises(MapError, match="in a wall"):
        gym.make("AntMaze-v0", maze_map=CORRIDOR, start_cell=(0, 0))
    with pytest.raises(MapError, match="outside"):
        gym.make("AntMaze-v0", maze_map=CORRIDOR, goal_cell=(5, 1))
    with pytest.raises(MapError, match="ragged"):
        gym.make("AntMaze-v0", maze_map=[[1, 1, 1], [1, 0], [1, 1, 1]])
    with pytest.raises(ValueError, match="render_mode"):
        AntMazeEnv(maze_map=CORRIDOR, render_mode="human")  # gym.make would wrap it in HumanRendering
    env = gym.make("AntMaze-v0", maze_map=CORRIDOR)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"reset_cell": (1, 1)})
    with pytest.raises(MapError, match="in a wall"):
        env.reset(options={"goal_cell": (0, 2)})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(7, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(8, np.nan, np.float32))
    u = env.unwrapped
    with pytest.raises(ValueError, match="shape"):
        u.set_state(np.zeros(30))
    with pytest.raises(ValueError, match="finite"):
        u.set_state(np.full(29, np.nan))
    with pytest.raises(ValueError, match="shape"):
        ANT.propagate(np.zeros((2, 28)), np.zeros((2, 3, 8)))
    with pytest.raises(ValueError, match="batch sizes"):
        ANT.propagate(np.zeros((2, 29)), np.zeros((3, 3, 8)))
    with pytest.raises(ValueError, match="NaN"):
        ANT.propagate(np.zeros((1, 29)), np.full((1, 3, 8), np.inf))
    with pytest.raises(ValueError, match="4.0 m cells"):
        ANT.in_collision(Maze.load(CORRIDOR, cell_size=1.0), np.zeros((1, 29)))
    with pytest.raises(ValueError, match="shape"):
        ANT.in_collision(Maze.load(CORRIDOR, cell_size=4.0), np.zeros((1, 6)))
    assert "AntMaze-v0" in ditree_envs.registration.ant_env_ids()
