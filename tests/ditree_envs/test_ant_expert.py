"""The ant expert: it walks to a nearby goal without flipping, its waypoints end at the exact goal,
its episodes replay exactly, and a tiny dataset round-trips through Minari."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium_robotics")

from ditree_envs.ant.robot import ANT  # noqa: E402
from ditree_envs.experts import ant_expert as ae  # noqa: E402
from ditree_envs.maze import Maze  # noqa: E402
from ditree_envs.scenarios import TRAIN_MAP  # noqa: E402


@pytest.fixture(scope="module")
def maze() -> Maze:
    return Maze.load(TRAIN_MAP, cell_size=ANT.cell_size)


def _straight_pair(maze: Maze, cells: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """The first free cell with ``cells`` free cells straight east of it."""
    g = maze.grid
    for r, c in maze.free_cells():
        if c + cells < g.shape[1] and not g[r, c:c + cells + 1].any():
            return (int(r), int(c)), (int(r), int(c + cells))
    raise AssertionError("no straight corridor")


@pytest.mark.parametrize("goal_cell, attempt", [((2, 3), 0), ((1, 3), 1), ((3, 5), 2), ((4, 2), 3)])
def test_walks_to_a_nearby_goal_without_flipping(goal_cell, attempt):
    room = Maze(np.pad(np.zeros((5, 5), np.uint8), 1, constant_values=1), ANT.cell_size, "room")
    cfg = ae.AntExpertConfig(action_noise=0.0)
    plan = ae.plan_episode(room, cfg, seed=3, attempt=attempt, max_steps=300, start_cell=(3, 3),
                           goal_cell=goal_cell)
    ep = ae.rollout(room, [plan], ae.GaitParams.load(), cfg, max_steps=300)[0]
    dist0 = np.hypot(*(ep.states[0, :2] - ep.goal))
    assert 4.0 <= dist0 <= 8.0
    assert ep.outcome == "success", ep.outcome
    assert np.all(ANT.up_z(ep.states) > 0.0)
    speed = (dist0 - np.hypot(*(ep.states[-1, :2] - ep.goal))) / (ep.steps * ANT.dt)
    assert speed > 0.5, speed


def test_cell_path_is_shortest_and_waypoints_end_at_the_exact_goal(maze):
    rng = np.random.default_rng(0)
    free = maze.free_cells()
    for _ in range(20):
        start, goal = (tuple(int(v) for v in free[i]) for i in rng.choice(len(free), 2, replace=False))
        path = ae.cell_path(maze, start, goal, rng)
        dist = maze.cell_distances(goal)
        assert tuple(path[0]) == start and tuple(path[-1]) == goal
        assert len(path) == dist[start] + 1
        assert np.all(np.abs(np.diff(path, axis=0)).sum(axis=1) == 1)
        goal_xy = maze.cell_to_world(goal) + np.array([0.3, -0.2])   # an off-centre goal stays exact
        wp = ae.waypoints_from_path(maze, path, goal_xy, 0.1, rng)
        assert len(wp) == len(path) - 1
        assert np.array_equal(wp[-1], goal_xy)
        assert np.all(np.abs(wp[:-1] - maze.cell_to_world(path[1:-1])) <= 0.1)


def test_follower_advances_and_finishes_on_the_goal(maze):
    start, goal = _straight_pair(maze, 2)
    path = ae.cell_path(maze, start, goal)
    goal_xy = maze.cell_to_world(goal)
    f = ae.WaypointFollower(maze, [path], goal_xy[None], [np.random.default_rng(0)], 0.6, 0.0)
    target, anchor, final = f.update(maze.cell_to_world(start)[None])
    assert np.allclose(target[0], maze.cell_to_world(path[1])) and not final[0]
    assert np.allclose(anchor[0], maze.cell_to_world(start))
    target, _, final = f.update(maze.cell_to_world(path[1])[None] + 0.1)   # within the switch radius
    assert np.array_equal(target[0], goal_xy) and final[0]


def test_episode_replays_through_propagate(maze):
    cfg = ae.AntExpertConfig(action_noise=0.2)
    plans = [ae.plan_episode(maze, cfg, seed=5, attempt=k, max_steps=80) for k in range(2)]
    for ep in ae.rollout(maze, plans, ae.GaitParams.load(), cfg, max_steps=80):
        assert ep.actions.dtype == np.float32
        replay = ANT.propagate(ep.states[:1], ep.actions[None].astype(np.float64))[0]
        np.testing.assert_array_equal(replay, ep.states)


def test_same_seed_same_episodes_for_any_batch_size(maze):
    cfg = ae.AntExpertConfig(action_noise=0.2)
    a = [ep for b in ae.generate(maze, 3, 7, config=cfg, max_steps=40, batch_size=1) for ep in b]
    b = [ep for b in ae.generate(maze, 3, 7, config=cfg, max_steps=40, batch_size=3) for ep in b]
    assert [e.plan.attempt for e in a] == [e.plan.attempt for e in b]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.states, y.states)


def test_clean_part_cuts_before_a_flip():
    s = np.zeros((51, ANT.state_dim))
    ep = ae.AntEpisode(plan=None, goal=np.zeros(2), states=s, actions=np.zeros((50, 8), np.float32),
                       outcome="flip")
    states, actions = ep.clean(cut_margin=20)
    assert len(actions) == 29 and len(states) == 30   # states[50] invalid; 20 steps before it dropped


def test_params_file_loads_and_rejects_unknown_keys(tmp_path):
    assert np.all(np.isfinite(ae.GaitParams.load().vector()))
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"params": {"freq": 2.0}}))
    assert ae.GaitParams.load(f).freq == 2.0
    f.write_text(json.dumps({"params": {"nope": 1.0}}))
    with pytest.raises(ValueError, match="nope"):
        ae.GaitParams.load(f)


def test_episode_replays_in_the_env(maze):
    from ditree_envs.ant.env import AntMazeEnv

    cfg = ae.AntExpertConfig(action_noise=0.2)
    plan = ae.plan_episode(maze, cfg, seed=9, attempt=0, max_steps=40)
    ep = ae.rollout(maze, [plan], ae.GaitParams.load(), cfg, max_steps=40)[0]
    env = AntMazeEnv(maze_map=TRAIN_MAP)
    env.reset(options={"start_cell": plan.start_cell, "goal_cell": plan.goal_cell,
                       "start_heading_deg": plan.heading_deg})
    np.testing.assert_array_equal(env.robot_state(), ep.states[0])
    for t, a in enumerate(ep.actions):
        env.step(a)
        np.testing.assert_array_equal(env.robot_state(), ep.states[t + 1])
    env.close()


def test_dataset_round_trip(tmp_path, monkeypatch, maze):
    minari = pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from ditree_envs.experts import dataset as ds
    from ditree_envs.experts.cli import main

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset_id = "test/antmaze-expert-v0"
    rc = main(["ant", "--episodes", "3", "--seed", "2", "--dataset-id", dataset_id, "--max-steps", "120",
               "--batch-size", "3", "--no-progress", "--expert", "waypoint_noise=0.05"])
    assert rc == 0
    path = ds.datasets_root() / dataset_id
    assert "expert success" in (path / "stats" / "stats.txt").read_text()
    assert (path / "stats" / "stats.png").is_file()
    data = minari.load_dataset(dataset_id)
    assert data.total_episodes == 3
    meta = data.storage.metadata["ditree"]
    assert meta["robot"] == "ant" and meta["config"]["action_noise"] == 0.2
    assert meta["config"]["waypoint_noise"] == 0.05   # --expert reached the generator
    for ep in data.iterate_episodes():
        obs = ep.observations
        T = len(ep.actions)
        assert obs["observation"].shape == (T + 1, 27) and obs["local_map"].shape == (T + 1, 16, 16)
        assert ep.actions.dtype == np.float32
        states = np.concatenate([obs["achieved_goal"], obs["observation"]], axis=1)
        replay = ANT.propagate(states[:1], ep.actions[None].astype(np.float64))[0]
        np.testing.assert_array_equal(replay, states)
        assert not ANT.in_collision(maze, states).any()
        assert ep.terminations[-1] or ep.truncations[-1]
    with pytest.raises(ds.DatasetExistsError):
        ae.generate_ant_dataset(1, seed=2, dataset_id=dataset_id, max_steps=20)
    assert main(["ant", "--episodes", "1", "--dataset-id", dataset_id, "--no-progress"]) == 1
    assert main(["ant", "--episodes", "1", "--dataset-id", "test/other-v0", "--no-progress",
                 "--expert", "action_noise=0.1"]) == 1   # that one is --noise
