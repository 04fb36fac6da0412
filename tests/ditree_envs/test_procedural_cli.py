"""``ditree-maps``: generate writes the paper's map and scenario files that the scenario reader
(and so ``ditree-bench run --scenario-file``) takes unchanged; show draws a contact sheet; bad
input is one ``error:`` line and exit status 2."""

from __future__ import annotations

import pytest

from ditree_envs import read_scenario_file
from ditree_envs.procedural_cli import main


def test_generate_spreads_the_count_and_show_draws(tmp_path, capsys):
    out = tmp_path / "gen"
    assert main(["generate", "--families", "maze,rooms,warehouse,forest", "--count", "6", "--seed", "4",
                 "--size", "16x12", "--out", str(out)]) == 0
    assert "wrote 6 maps" in capsys.readouterr().out
    header = (out / "scenarios.csv").read_text().splitlines()[0]
    assert header == "scenario_name,maze_name,start_row,start_col,start_deg,goal_row,goal_col"
    table = read_scenario_file(out / "scenarios.csv")
    families = [s.map_name.split("-")[0] for s in table]
    assert families == ["maze", "rooms", "warehouse", "forest", "maze", "rooms"]
    for sc in table:
        assert sc.map_path == str(out / "maps" / f"{sc.map_name}.csv")
        assert sc.maze().shape == (12, 16)
    assert main(["show", str(out), "--columns", "3"]) == 0
    png = out / "contact_sheet.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, words", [
    (["--families", "maze,swamp", "--count", "2"], "unknown map family 'swamp'"),
    (["--families", "forest", "--density", "0.9", "--count", "1"], "leaves no connected free region"),
    (["--families", "maze", "--size", "4x4", "--count", "1"], "too small for family 'maze'"),
    (["--families", "maze", "--size", "5x5", "--min-distance", "30", "--count", "1"],
     "too small for the car"),
    (["--count", "0"], "count must be at least 1"),
])
def test_bad_input_is_one_error_line_and_exit_2(tmp_path, capsys, args, words):
    out = tmp_path / "gen"
    with pytest.raises(SystemExit) as exc:
        main(["generate", *args, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("ditree-maps: error: ") and words in err and err.count("\n") == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_show_without_a_table_is_an_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["show", str(tmp_path)])
    assert exc.value.code == 2 and "no scenarios.csv" in capsys.readouterr().err
