"""benchmarks.tune_tracking: settings compared by execution on validation maps; test maps refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.tune_tracking import main

TEST_TABLE = Path(__file__).resolve().parents[2] / "ditree_envs/assets/scenarios/test_scenarios_car.csv"


def test_test_maps_and_unknown_controllers_are_refused(capsys):
    with pytest.raises(SystemExit):
        main(["--variant", "x=ditree", "--no-builtin", "--scenario-file", str(TEST_TABLE)])
    assert "are on test maps" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--variant", "x=ditree", "--controllers", "mpc,lqr"])
    assert "unknown controller(s) lqr" in capsys.readouterr().err


def test_nominal_car_reaches_the_goal_on_every_plan(capsys):
    # level 0 is the nominal car: open loop replays each plan exactly, so every run reaches the goal
    assert main(["--variant", "u=rrt-uniform", "--seeds", "1",
                 "--budget", "20", "--levels", "0", "--perturbations", "1",
                 "--controllers", "open-loop,mpc"]) == 0
    out = capsys.readouterr().out
    assert "planned 3/3 within 20 s" in out
    assert "(to the first path " in out and "median planned duration " in out
    assert "open-loop         0     3     3 (100.0 %)        0       0.0000" in out
    assert "mpc               0     3     3 (100.0 %)        0" in out
