"""Bad env arguments get an error that names the problem: fractional cells, headings that are
not finite, stepping before reset. A huge heading is wrapped, so observations stay in the space."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

import ditree_envs  # noqa: F401  (registers the env ids)
from ditree_envs.car.env import CarMazeEnv
from ditree_envs.maze import MapError
from ditree_envs.reset import check_heading


@pytest.mark.parametrize("cell", [(1.7, 1.2), (1, 1.5), (math.nan, 1), (math.inf, 1), ("1", 1), (True, 1)])
def test_a_start_cell_that_is_not_whole_numbers_is_an_error(cell):
    with pytest.raises(MapError, match=r"start cell must be a \(row, col\) pair of whole numbers, got"):
        CarMazeEnv(scenario="Race", start_cell=cell)


def test_integral_float_cells_still_work():
    env = CarMazeEnv(scenario="Race", start_cell=(1.0, np.int64(1)))
    env.reset(seed=0)
    assert env.planning_problem().meta["start_cell"] == (1, 1)


def test_the_start_cell_option_of_reset_is_checked_too():
    env = CarMazeEnv(scenario="Race")
    with pytest.raises(MapError, match=r"got \(1.7, 1.2\)"):
        env.reset(seed=0, options={"start_cell": (1.7, 1.2)})


@pytest.mark.parametrize("heading", [math.nan, math.inf, -math.inf])
def test_a_heading_that_is_not_finite_is_named_as_such(heading):
    with pytest.raises(ValueError, match="start_heading_deg must be finite"):
        gym.make("CarMaze-Race-v0", start_heading_deg=heading)
    env = CarMazeEnv(scenario="Race")
    with pytest.raises(ValueError, match="start_heading_deg must be finite"):
        env.reset(seed=0, options={"start_heading_deg": heading})


def test_a_heading_that_is_not_a_number_is_named_as_such():
    with pytest.raises(ValueError, match="start_heading_deg must be a number of degrees, got 'north'"):
        CarMazeEnv(scenario="Race", start_heading_deg="north")


@pytest.mark.parametrize("heading", [1e300, -1e300, 1e17, 7e5])
def test_a_huge_heading_is_wrapped_into_the_observation_space(heading):
    env = CarMazeEnv(scenario="Race", start_heading_deg=heading)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert -2 * math.pi < obs["state"][2] < 2 * math.pi
    obs, *_ = env.step(np.zeros(2, dtype=np.float32))
    assert env.observation_space.contains(obs)


def test_headings_within_a_turn_are_unchanged():
    assert [check_heading(h) for h in (270.0, -90.0, 0.0, 359.5)] == [270.0, -90.0, 0.0, 359.5]
    assert check_heading(450.0) == 90.0 and check_heading(None) is None


def test_step_before_reset_is_an_error_on_the_raw_env():
    env = CarMazeEnv(scenario="Race")
    with pytest.raises(ResetNeeded, match=r"step\(\) called before reset\(\); call reset\(\) first"):
        env.step(np.zeros(2, dtype=np.float32))
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))


def test_ant_step_before_reset_and_bad_cells():
    pytest.importorskip("gymnasium_robotics")
    from ditree_envs.ant.env import AntMazeEnv

    with pytest.raises(MapError, match="whole numbers, got"):
        AntMazeEnv(scenario="Race", start_cell=(1.7, 1.2))
    env = AntMazeEnv(scenario="Race", start_heading_deg=1e300)
    try:
        with pytest.raises(ResetNeeded, match="before reset"):
            env.step(np.zeros(8))
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        with pytest.raises(ValueError, match="must be finite"):
            env.reset(seed=0, options={"start_heading_deg": math.nan})
    finally:
        env.close()


# --- ditree-dataset ----------------------------------------------------------------------------
TINY = "1,1,1,1\n1,0,0,1\n1,0,0,1\n1,1,1,1\n"


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_dataset_on_a_map_without_distant_cells_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    pytest.importorskip("minari")
    from ditree_envs.experts.cli import main

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    (tmp_path / "tiny.csv").write_text(TINY)
    assert main(["car", "--episodes", "1", "--map", str(tmp_path / "tiny.csv"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "ditree-dataset car: error: map 'tiny' has no two connected free cells 3 or more grid steps " \
           "apart" in err and "Traceback" not in err


def test_dataset_start_removes_what_a_killed_writer_left(tmp_path, monkeypatch, capsys):
    pytest.importorskip("minari")
    from ditree_envs.experts.cli import main

    root = tmp_path / "datasets"
    stale = root / f".ditree-tmp-{_dead_pid()}-0123abcd"
    live = root / f".ditree-tmp-{os.getpid()}-0123abcd"  # a writer still running: kept
    for d in (stale, live):
        (d / "ditree" / "x-v0" / "data").mkdir(parents=True)
        (d / "ditree" / "x-v0" / "data" / "main_data.hdf5").write_bytes(b"\0" * 3 * 2**20)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    (tmp_path / "tiny.csv").write_text(TINY)
    main(["car", "--episodes", "1", "--map", str(tmp_path / "tiny.csv"), "--no-progress"])
    err = capsys.readouterr().err
    assert not stale.exists() and live.exists()
    assert ("ditree-dataset: removed 1 temporary folder(s) left by a killed dataset writer (3.0 MB): "
            f"{stale}") in err
