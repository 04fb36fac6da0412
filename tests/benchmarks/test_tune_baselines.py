"""``python -m benchmarks.tune_baselines`` refuses to tune on test scenarios or test maps."""

from __future__ import annotations

import pytest

from benchmarks import tune_baselines
from ditree_envs.scenarios import get_scenario

HEADER = "scenario_name,maze_name,start_row,start_col,start_deg,goal_row,goal_col\n"


class _Started(Exception):
    """Raised where the tuning run would start its worker pool: the checks let it through."""


@pytest.fixture(autouse=True)
def no_pool(monkeypatch):
    def refuse(*args, **kwargs):
        raise _Started

    monkeypatch.setattr(tune_baselines.mp, "get_context", refuse)


def _row(name: str, scenario: str) -> str:
    sc = get_scenario(scenario)
    return (f"{name},{sc.map_name},{sc.start_cell[0]},{sc.start_cell[1]},{sc.start_heading_deg:g},"
            f"{sc.goal_cell[0]},{sc.goal_cell[1]}\n")


def test_a_scenario_file_on_a_test_map_is_refused(tmp_path, capsys):
    f = tmp_path / "tune.csv"
    f.write_text(HEADER + _row("MyVal", "ValSmall") + _row("MyRace", "Race"))
    with pytest.raises(SystemExit) as exc:
        tune_baselines.main(["rrt", "--scenario-file", str(f), "--seeds", "1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"{f}: ['MyRace'] are on test maps" in err, err


def test_a_scenario_file_on_validation_maps_is_accepted(tmp_path):
    f = tmp_path / "tune.csv"
    f.write_text(HEADER + _row("MyVal", "ValSmall") + _row("MyValXL", "ValXL"))
    with pytest.raises(_Started):
        tune_baselines.main(["rrt", "--scenario-file", str(f), "--seeds", "1"])


def test_test_scenarios_are_refused_by_name(capsys):
    with pytest.raises(SystemExit) as exc:
        tune_baselines.main(["rrt", "--scenarios", "ValSmall", "Race"])
    assert exc.value.code == 2
    assert "['Race'] are test scenarios" in capsys.readouterr().err
    with pytest.raises(_Started):
        tune_baselines.main(["rrt", "--scenarios", "ValSmall"])


def test_a_test_map_copied_under_another_name_is_refused(tmp_path, capsys):
    """The check compares the maps' cells, not only their names."""
    import shutil

    from ditree_envs.maze import builtin_map_path

    sc = get_scenario("Race")
    (tmp_path / "maps").mkdir()
    shutil.copy(builtin_map_path(sc.map_name), tmp_path / "maps" / "my_track.csv")
    f = tmp_path / "tune.csv"
    f.write_text(HEADER + f"Mine,my_track,{sc.start_cell[0]},{sc.start_cell[1]},0,"
                          f"{sc.goal_cell[0]},{sc.goal_cell[1]}\n")
    with pytest.raises(SystemExit):
        tune_baselines.main(["rrt", "--scenario-file", str(f), "--seeds", "1"])
    assert "['Mine'] are on test maps" in capsys.readouterr().err
