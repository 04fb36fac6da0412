"""``ditree-dataset car --families ... --map-seeds A:B``: expert data spread over generated maps
(and a share on the training maze). Every episode names its map and replays on it; the same seed
gives the same dataset; seeds reserved for validation, the OOD suites or the envs are refused;
the training loader reads the result."""

from __future__ import annotations

import numpy as np
import pytest

import ditree_envs  # noqa: F401  (registers the env ids)
from ditree_envs.car import dynamics
from ditree_envs.car.robot import CAR
from ditree_envs.experts.cli import main
from ditree_envs.procedural import GenerationError, check_training_seeds, generate_map

minari = pytest.importorskip("minari")
pytest.importorskip("h5py")

ARGS = ["car", "--episodes", "6", "--seed", "5", "--families", "maze,forest", "--map-seeds",
        "100000:100002", "--size", "12x10", "--map-share", "0.34", "--no-progress", "--batch-size", "4"]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """A private Minari root with the same small dataset written twice (ids a and b)."""
    path = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(path))
    for name in ("a", "b"):
        assert main([*ARGS, "--dataset-id", f"gen/{name}-v0"]) == 0
    yield path
    mp.undo()


@pytest.fixture
def minari_root(root, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def _episodes(dataset_id: str):
    data = minari.load_dataset(dataset_id)
    metas = list(data.storage.get_episode_metadata(range(data.total_episodes)))
    return data, list(data.iterate_episodes()), metas


def test_episodes_are_spread_over_the_maps_and_name_them(minari_root):
    data, eps, metas = _episodes("gen/a-v0")
    assert len(eps) == 6
    names = [m["map_name"] for m in metas]
    assert names == ["D4RL_large"] * 2 + ["maze-s100000-0000"] * 2 + ["forest-s100001-0000"] * 2
    assert [m.get("map_seed") for m in metas[2:]] == [100000, 100000, 100001, 100001]
    gen = data.storage.metadata["ditree"]["generated_maps"]
    assert gen["families"] == ["maze", "forest"] and list(gen["map_seeds"]) == [100000, 100002]
    assert [m["name"] for m in gen["maps"]] == ["maze-s100000-0000", "forest-s100001-0000"]
    assert gen["episodes_on_map"] == 2
    assert data.recover_environment().spec.id == "CarMaze-Procedural-v0"


def test_episodes_replay_on_their_regenerated_maps(minari_root):
    _, eps, metas = _episodes("gen/a-v0")
    for ep, meta in list(zip(eps, metas))[2:]:
        maze = generate_map(meta["map_family"], int(meta["map_seed"]), 0, "12x10")[0].scaled(CAR.cell_size)
        s = ep.observations["state"]
        replay = dynamics.propagate(s[:1], ep.actions[None].astype(np.float64))[0]
        np.testing.assert_allclose(replay, s, atol=1e-9)
        assert not CAR.in_collision(maze, s).any()
        np.testing.assert_array_equal(ep.observations["local_map"], CAR.local_map(maze, s))


def test_same_seed_same_dataset(minari_root):
    _, a, ma = _episodes("gen/a-v0")
    _, b, mb = _episodes("gen/b-v0")
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.observations["state"], y.observations["state"])
    assert [m["map_name"] for m in ma] == [m["map_name"] for m in mb]


def test_the_training_loader_reads_it(minari_root):
    from planners.learning.data import ChunkDataset, load_minari_episodes

    episodes = load_minari_episodes("gen/a-v0", robot="car")
    assert len(episodes) == 6
    assert len(ChunkDataset(episodes, 64)) == sum(len(e.actions) for e in episodes)


def test_stats_subcommand_measures_on_each_map(minari_root, capsys):
    assert main(["stats", "gen/a-v0"]) == 0
    assert "episodes below 0.05 m: 0" in capsys.readouterr().out


@pytest.mark.parametrize("seeds, reserved", [
    ("1000:1010", "validation split"), ("9990:10010", "validation split"),
    ("10000:10001", "OOD test suites"), ("500:600", "examples"),
    (f"{2**32 - 1}:{2**32 + 1}", "procedural envs")])
def test_a_reserved_seed_range_is_refused(seeds, reserved, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    rc = main(["car", "--episodes", "4", "--families", "maze", "--map-seeds", seeds,
               "--dataset-id", "gen/bad-v0", "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "reserved for" in err and reserved in err
    assert not (tmp_path / "gen").exists()


@pytest.mark.parametrize("extra, message", [
    (["--families", "maze"], "--map-seeds"),
    (["--map-seeds", "100000:100002"], "need --families"),
    (["--families", "swamp", "--map-seeds", "100000:100002"], "unknown map family 'swamp'"),
    (["--families", "maze", "--map-seeds", "100002:100000"], "empty range"),
    (["--families", "maze", "--map-seeds", "20000:30000"], "outside the training range"),
    (["--families", "maze", "--map-seeds", "100000:100010"], "cannot cover 10 maps"),
    (["--families", "maze", "--map-seeds", "100000:100002", "--map-share", "1"], "--map-share")])
def test_bad_generated_map_arguments(extra, message, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert main(["car", "--episodes", "4", "--dataset-id", "gen/bad-v0", "--no-progress", *extra]) == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "gen").exists()


def test_an_interrupted_generated_write_leaves_nothing(tmp_path, monkeypatch):
    from ditree_envs.experts import car_expert

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    real, calls = car_expert.generate, {"n": 0}

    def interrupted(*args, **kw):
        calls["n"] += 1
        if calls["n"] == 2:  # the second map
            raise KeyboardInterrupt
        yield from real(*args, **kw)

    monkeypatch.setattr(car_expert, "generate", interrupted)
    assert main([*ARGS, "--dataset-id", "gen/cut-v0"]) == 130
    assert not (tmp_path / "gen" / "cut-v0").exists()
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".ditree-")] == []


def test_check_training_seeds():
    assert check_training_seeds(200_000, 200_200) == (200_000, 200_200)
    with pytest.raises(GenerationError, match="OOD"):
        check_training_seeds(19_999, 100_001)
