"""``ditree-dataset ant --families ... --map-seeds A:B``: the ant's expert data spread over generated
maps and the training maze. Every episode names its map and replays on it without touching a wall;
the training loader recomputes the ant's yaw-frame inputs on the episode's own regenerated map."""

from __future__ import annotations

import numpy as np
import pytest

import ditree_envs  # noqa: F401  (registers the env ids)
from ditree_envs.ant.robot import ANT
from ditree_envs.experts.cli import main
from ditree_envs.procedural import generate_map

minari = pytest.importorskip("minari")
pytest.importorskip("h5py")

ARGS = ["ant", "--episodes", "5", "--seed", "3", "--families", "forest,rooms", "--map-seeds",
        "100000:100002", "--size", "12x12", "--map-share", "0.2", "--max-steps", "60", "--no-progress",
        "--batch-size", "4"]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    path = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(path))
    assert main([*ARGS, "--dataset-id", "gen/ant-v0"]) == 0
    yield path
    mp.undo()


@pytest.fixture
def data(root, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return minari.load_dataset("gen/ant-v0")


def test_episodes_name_their_maps_and_replay_on_them(data):
    metas = list(data.storage.get_episode_metadata(range(data.total_episodes)))
    assert [m["map_name"] for m in metas] == (["D4RL_large"] + ["forest-s100000-0000"] * 2
                                              + ["rooms-s100001-0000"] * 2)
    assert [m.get("map_seed") for m in metas[1:]] == [100000, 100000, 100001, 100001]
    gen = data.storage.metadata["ditree"]["generated_maps"]
    assert gen["families"] == ["forest", "rooms"] and gen["episodes_on_map"] == 1
    assert data.recover_environment().spec.id == "AntMaze-Procedural-v0"
    for ep, meta in list(zip(data.iterate_episodes(), metas))[1:]:
        maze = generate_map(meta["map_family"], int(meta["map_seed"]), 0, "12x12")[0].scaled(ANT.cell_size)
        obs = ep.observations
        states = np.concatenate([obs["achieved_goal"], obs["observation"]], axis=1)
        replay = ANT.propagate(states[:1], ep.actions[None].astype(np.float64))[0]
        np.testing.assert_array_equal(replay, states)
        assert not ANT.in_collision(maze, states).any()
        np.testing.assert_array_equal(obs["local_map"], ANT.local_map(maze, states))


def test_the_loader_recomputes_inputs_on_each_episodes_map(data):
    from ditree_envs.experts.dataset import dataset_mazes
    from planners.learning.data import load_minari_episodes
    from planners.learning.features import robot_features

    features = robot_features("ant")
    _, mazes = dataset_mazes(data, ANT.cell_size)
    assert [m.shape for m in mazes] == [(9, 12)] + [(12, 12)] * 4
    episodes = load_minari_episodes("gen/ant-v0", robot="ant")
    assert len(episodes) == 5
    goals = [raw.observations["desired_goal"] for raw in data.iterate_episodes()]
    for ep, goal, maze in zip(episodes, goals, mazes):
        local_map, rel = features.view(features.robot_object(), maze, ep.state, goal)
        np.testing.assert_array_equal(ep.local_map, local_map)
        np.testing.assert_array_equal(ep.goal, rel)
    # the generated maps' views differ from what the training maze would give
    other = features.view(features.robot_object(), mazes[0], episodes[1].state, goals[1])[0]
    assert not np.array_equal(other, episodes[1].local_map)


def test_a_bad_family_is_refused_before_anything_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert main(["ant", "--episodes", "2", "--families", "swamp", "--map-seeds", "100000:100002",
                 "--dataset-id", "gen/bad-v0", "--no-progress"]) == 1
    assert "unknown map family 'swamp'" in capsys.readouterr().err
    assert not (tmp_path / "gen").exists()
