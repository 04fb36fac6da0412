"""The car expert and ``ditree-dataset``: a small dataset round-trips through Minari, every episode
replays exactly from its first state and stays collision-free, writing is all-or-nothing."""

from __future__ import annotations

import numpy as np
import pytest

import ditree_envs  # noqa: F401  (registers the env ids)
from ditree_envs.car import dynamics
from ditree_envs.car.robot import CAR
from ditree_envs.collision import DiscChecker
from ditree_envs.experts import car_expert as ce
from ditree_envs.experts import dataset as dsmod
from ditree_envs.experts.cli import main
from ditree_envs.maze import Maze
from ditree_envs.scenarios import TRAIN_MAP

minari = pytest.importorskip("minari")
pytest.importorskip("h5py")

DATASET_ID = "test/carmaze-expert-v0"
N_EPISODES = 6


@pytest.fixture(scope="module")
def maze() -> Maze:
    return Maze.load(TRAIN_MAP, cell_size=CAR.cell_size)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """A private Minari root holding one small dataset made by the CLI."""
    path = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(path))
    rc = main(["car", "--episodes", str(N_EPISODES), "--seed", "1", "--dataset-id", DATASET_ID,
               "--no-progress", "--batch-size", "4"])
    assert rc == 0
    yield path
    mp.undo()


@pytest.fixture
def minari_root(root, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def _hidden(path):
    return [p.name for p in path.iterdir() if p.name.startswith(".ditree-")]


# --- the written dataset ---------------------------------------------------------------------
def test_dataset_loads_with_env_observation_format(minari_root):
    data = minari.load_dataset(DATASET_ID)
    assert data.total_episodes == N_EPISODES
    env = data.recover_environment()
    assert env.spec.id == "CarMaze-Train-v0"
    assert data.observation_space == env.observation_space
    assert data.action_space == env.action_space
    for ep in data.iterate_episodes():
        T = len(ep.actions)
        obs = ep.observations
        assert set(obs) == {"state", "goal", "local_map"}
        assert obs["state"].shape == (T + 1, 6) and obs["state"].dtype == np.float64
        assert obs["goal"].shape == (T + 1, 2)
        assert obs["local_map"].shape == (T + 1, 20, 20) and obs["local_map"].dtype == np.float32
        assert ep.actions.dtype == np.float32
        assert np.all(ep.actions >= dynamics.ACTION_LOW) and np.all(ep.actions <= dynamics.ACTION_HIGH)
        assert ep.terminations[-1] and not ep.terminations[:-1].any() and not ep.truncations.any()
        assert ep.rewards[-1] == 1.0 and ep.infos["success"][-1]
        assert len(ep.infos["distance_to_goal"]) == T + 1


def test_every_episode_replays_exactly_and_collision_free(minari_root, maze):
    data = minari.load_dataset(DATASET_ID)
    for ep in data.iterate_episodes():
        s = ep.observations["state"]
        replay = dynamics.propagate(s[:1], ep.actions[None].astype(np.float64))[0]
        np.testing.assert_allclose(replay, s, rtol=0, atol=1e-12)
        assert not CAR.in_collision(maze, replay).any()
        meta = next(iter(data.storage.get_episode_metadata([ep.id])))
        goal = maze.cell_to_world(meta["options"]["goal_cell"])
        dist = np.hypot(*(replay[:, :2] - goal).T)
        assert dist[-1] < CAR.goal_tolerance and (dist[:-1] >= CAR.goal_tolerance).all()
        np.testing.assert_array_equal(ep.observations["local_map"], CAR.local_map(maze, s))
        np.testing.assert_allclose(ep.observations["goal"], CAR.relative_goal(s, goal))


def test_episode_replays_in_the_recovered_env(minari_root):
    data = minari.load_dataset(DATASET_ID)
    ep = data[0]
    meta = next(iter(data.storage.get_episode_metadata([0])))
    env = data.recover_environment()
    obs, _ = env.reset(seed=int(meta["seed"]), options=meta["options"])
    np.testing.assert_array_equal(obs["state"], ep.observations["state"][0])
    for t, a in enumerate(ep.actions):
        obs, reward, terminated, truncated, info = env.step(a)
        np.testing.assert_array_equal(obs["state"], ep.observations["state"][t + 1])
    assert terminated and info["success"] and reward == 1.0


def test_metadata_describes_episodes_and_generator(minari_root):
    data = minari.load_dataset(DATASET_ID)
    meta = next(iter(data.storage.get_episode_metadata([1])))
    assert meta["map_name"] == TRAIN_MAP
    assert {"start_cell", "goal_cell", "start_heading_deg"} <= set(meta["options"])
    assert {"cruise_speed", "corner_radius", "lookahead", "noise_steer"} <= set(meta["expert"])
    assert meta["path_cells"].shape[1] == 2
    gen = data.storage.metadata["ditree"]
    assert gen["seed"] == 1 and gen["map_name"] == TRAIN_MAP and gen["report"]["kept"] == N_EPISODES
    assert (minari_root / DATASET_ID / "stats" / "stats.png").is_file()


def test_stats_subcommand(minari_root, tmp_path, capsys):
    assert main(["stats", DATASET_ID, "--stats-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"episodes {N_EPISODES}," in out and "clearance" in out
    assert (tmp_path / "stats.txt").is_file() and (tmp_path / "stats.png").is_file()


# --- safe writing and bad arguments ----------------------------------------------------------
def test_existing_dataset_needs_force(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    args = ["car", "--episodes", "2", "--seed", "5", "--dataset-id", "tt/x-v0", "--no-progress"]
    assert main(args) == 0
    assert main(args) == 1
    assert "--force" in capsys.readouterr().err
    assert main(["car", "--episodes", "1", "--seed", "6", "--dataset-id", "tt/x-v0", "--no-progress",
                 "--force"]) == 0
    assert minari.load_dataset("tt/x-v0").total_episodes == 1
    assert _hidden(tmp_path) == []


def _interrupting(maze, n_before: int):
    def batches():
        eps = next(ce.generate(maze, n_before, seed=2, batch_size=n_before))
        yield [(dsmod.car_episode_buffer(ep, maze, i), dsmod.car_episode_metadata(ep, TRAIN_MAP))
               for i, ep in enumerate(eps)]
        raise KeyboardInterrupt
    return batches()


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch, maze):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        dsmod.write_dataset("tt/broken-v0", _interrupting(maze, 2), dsmod.car_env_spec(TRAIN_MAP))
    assert not (tmp_path / "tt" / "broken-v0").exists()
    assert _hidden(tmp_path) == []
    assert "tt/broken-v0" not in minari.list_local_datasets()


def test_interrupted_overwrite_keeps_the_old_dataset(tmp_path, monkeypatch, maze):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert main(["car", "--episodes", "1", "--seed", "3", "--dataset-id", "tt/keep-v0", "--no-progress"]) == 0
    with pytest.raises(KeyboardInterrupt):
        dsmod.write_dataset("tt/keep-v0", _interrupting(maze, 2), dsmod.car_env_spec(TRAIN_MAP), force=True)
    assert minari.load_dataset("tt/keep-v0").total_episodes == 1
    assert _hidden(tmp_path) == []


@pytest.mark.parametrize("argv", [["car", "--episodes", "0"], ["car", "--episodes", "-3"],
                                  ["car", "--episodes", "x"], ["plane", "--episodes", "3"], []])
def test_bad_arguments_are_rejected_by_the_parser(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["car", "--episodes", "3", "--map", "no_such_map"], "unknown or invalid map"),
    (["car", "--episodes", "3", "--dataset-id", "noversion"], "invalid dataset id"),
    (["car", "--episodes", "3", "--dataset-id", "bad id-v0"], "invalid dataset id"),
    (["car", "--episodes", "3", "--max-steps", "5000"], "time limit"),
])
def test_bad_values_give_a_clear_error(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert main(argv + ["--no-progress"]) == 1
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_expert_overrides_reach_every_episode_and_the_metadata(tmp_path, monkeypatch):
    """``--expert cruise_speed=3.0:3.6 --expert min_path_cells=4``: every episode draws its cruise
    speed from the new range, and the dataset's metadata records the config it was made with."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert main(["car", "--episodes", "3", "--seed", "2", "--dataset-id", "tt/fast-v0", "--no-progress",
                 "--expert", "cruise_speed=3.0:3.6", "--expert", "min_path_cells=4"]) == 0
    data = minari.load_dataset("tt/fast-v0")
    speeds = [m["expert"]["cruise_speed"] for m in data.storage.get_episode_metadata(range(3))]
    assert all(3.0 <= v <= 3.6 for v in speeds)
    config = data.storage.metadata["ditree"]["config"]
    assert list(config["cruise_speed"]) == [3.0, 3.6] and config["min_path_cells"] == 4
    assert list(config["lateral_accel"]) == list(ce.CarExpertConfig().lateral_accel)   # the rest as before


@pytest.mark.parametrize("override, message", [
    ("cruise_speed=3.6:1.0", "cruise_speed: low 3.6 > high 1.0"),
    ("warp_speed=9", "NAME one of cruise_speed"),
    ("cruise_speed", "NAME one of"),
    ("cruise_speed=fast", "expected LOW:HIGH"),
    ("cruise_speed=1:2:3", "expected LOW:HIGH"),
    ("min_path_cells=2.5", "expected a whole number"),
    ("lateral_accel=nan:4", "not a finite number"),
    ("max_offset=0.4", "max_offset must be in"),
])
def test_bad_expert_overrides_are_named(override, message, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert main(["car", "--episodes", "2", "--expert", override, "--no-progress"]) == 1
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_python_dash_m_reports_errors_in_one_line(tmp_path):
    """``python -m ditree_envs.experts.cli`` reports a bad argument as the entry point does: one
    line and exit status 1, no traceback."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path)}
    run = subprocess.run([sys.executable, "-m", "ditree_envs.experts.cli", "car", "--episodes", "2",
                          "--expert", "cruise_speed=4:1", "--no-progress"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 1 and "Traceback" not in run.stderr
    assert "cruise_speed: low 4.0 > high 1.0" in run.stderr


def test_stats_of_a_missing_dataset(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert main(["stats", "tt/none-v0"]) == 1
    assert "no dataset" in capsys.readouterr().err


# --- the expert itself -----------------------------------------------------------------------
def test_same_seed_same_episodes_for_any_batch_size(maze):
    a = [ep for batch in ce.generate(maze, 5, seed=11, batch_size=2) for ep in batch]
    b = [ep for batch in ce.generate(maze, 5, seed=11, batch_size=8) for ep in batch]
    assert [ep.plan.attempt for ep in a] == [ep.plan.attempt for ep in b]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.states, y.states)
        np.testing.assert_array_equal(x.actions, y.actions)


def test_reference_keeps_clearance_from_walls(maze):
    cfg = ce.CarExpertConfig()
    point = DiscChecker(maze, 0.0)
    for k in range(40):
        p = ce.plan_episode(maze, cfg, master_seed=4, attempt=k, max_steps=10)
        ref = p.ref_xy[: len(p.ref_xy) - int(ce.REF_EXTENSION / ce.REF_DS)]
        assert point.clearance(ref[:, 0], ref[:, 1]).min() >= 0.5 - cfg.max_offset - 0.01
        assert p.path_cells[0].tolist() == list(p.start_cell)
        assert p.path_cells[-1].tolist() == list(p.goal_cell)
        assert len(p.path_cells) - 1 >= cfg.min_path_cells


def test_drop_rate_is_low_and_reported(maze):
    report = ce.GenerationReport()
    kept = [ep for batch in ce.generate(maze, 60, seed=7, batch_size=64, report=report) for ep in batch]
    assert len(kept) == 60 == report.kept
    assert report.attempts - report.kept == sum(report.dropped.values())
    assert report.as_dict()["drop_rate"] <= 0.1
    assert {ep.plan.aligned_start for ep in kept} == {True, False}   # both kinds of start occur
    margin = ce.CarExpertConfig().min_clearance
    for ep in kept:
        assert not CAR.in_collision(maze, ep.states).any()
        assert CAR.clearance(maze, ep.states).min() >= margin
