"""Bad scenario and map files get a MapError that names the file and the line, never a
traceback from deep inside, and a scenario file can name only its own maps or built-in ones."""

from __future__ import annotations

from pathlib import Path

import pytest

from ditree_envs.maze import MapError, Maze
from ditree_envs.scenarios import read_scenario_file

HEADER = "scenario_name,maze_name,start_row,start_col,start_deg,goal_row,goal_col\n"
GRID = "1,1,1,1\n1,0,0,1\n1,0,0,1\n1,1,1,1\n"


def _table(tmp_path: Path, rows: str, maps: dict[str, str] | None = None) -> Path:
    (tmp_path / "maps").mkdir(exist_ok=True)
    for name, text in (maps or {"tiny": GRID}).items():
        (tmp_path / "maps" / f"{name}.csv").write_text(text)
    f = tmp_path / "scenarios.csv"
    f.write_text(HEADER + rows)
    return f


def test_a_good_table_reads(tmp_path):
    sc = read_scenario_file(_table(tmp_path, "a,tiny,1,1,0,2,2\nb,boxes,1,1,0,2,2\n"))
    assert [s.name for s in sc] == ["a", "b"]
    assert sc[0].map_path.endswith("tiny.csv") and sc[1].map_path is None  # b: the built-in map
    assert sc[0].maze().shape == (4, 4)


def test_duplicate_scenario_names_are_rejected(tmp_path):
    f = _table(tmp_path, "a,tiny,1,1,0,2,2\na,tiny,2,2,0,1,1\n")
    with pytest.raises(MapError, match=r"scenarios.csv, line 3: duplicate scenario_name 'a' "
                                       r"\(first on line 2\)"):
        read_scenario_file(f)


def test_paper_and_short_names_of_one_scenario_are_duplicates(tmp_path):
    f = _table(tmp_path, "boxes,boxes,1,1,0,2,2\nWarehouse1,boxes,1,1,0,2,2\n")
    with pytest.raises(MapError, match="duplicate scenario_name 'Warehouse1'"):
        read_scenario_file(f)


@pytest.mark.parametrize("row, msg", [
    ("a,tiny,1,1,0,2,2,extra\n", r"line 2: 8 fields, but the header has 7"),
    ("a,tiny,1,1\n", r"line 2: 4 fields, but the header has 7"),
    ("a,tiny,1.5,1,0,2,2\n", r"line 2: invalid literal"),
    ("a,tiny,1,1,nan,2,2\n", r"line 2: start_deg must be finite"),
    (",tiny,1,1,0,2,2\n", r"line 2: empty scenario_name"),
])
def test_malformed_rows_name_the_line(tmp_path, row, msg):
    with pytest.raises(MapError, match=msg):
        read_scenario_file(_table(tmp_path, row))


@pytest.mark.parametrize("name", ["/etc/hostname", "../maps/tiny", "maps/tiny", "..", ".hidden",
                                  "a\\b", ""])
def test_maze_name_cannot_name_a_file_outside_the_maps(tmp_path, name):
    f = _table(tmp_path, f"a,{name},1,1,0,2,2\n")
    with pytest.raises(MapError, match="is not a map name") as info:
        read_scenario_file(f)
    assert "line 2" in str(info.value)


def test_an_unknown_map_is_neither_local_nor_built_in(tmp_path):
    f = _table(tmp_path, "a,hostname,1,1,0,2,2\n")
    with pytest.raises(MapError, match=r"line 2: map 'hostname' is neither .*maps/hostname.csv nor a "
                                       r"built-in map"):
        read_scenario_file(f)


def test_a_map_error_never_quotes_the_file(tmp_path):
    secret = "s3cr3t-token"
    f = _table(tmp_path, "a,leak,1,1,0,2,2\n", maps={"leak": f"{secret}\n"})
    sc = read_scenario_file(f)
    with pytest.raises(MapError) as info:
        sc[0].maze()
    assert secret not in str(info.value) and "row 0, column 0" in str(info.value)


@pytest.mark.parametrize("data, what", [(b"scenario_name\n\x00\x00\x00\x00", "a NUL byte"),
                                        (b"scenario_name,maze_name\n\xff\xfe\n", "not UTF-8")])
def test_a_binary_scenario_file_is_rejected(tmp_path, data, what):
    f = tmp_path / "bin.csv"
    f.write_bytes(data)
    with pytest.raises(MapError, match=rf"scenario file .*bin.csv, line \d+: not a text CSV file .*{what}"):
        read_scenario_file(f)


def test_a_binary_map_file_is_rejected(tmp_path):
    f = tmp_path / "bin.csv"
    f.write_bytes(b"1,1,1\n1,0,1\n\xc3\x28,1,1\n")
    with pytest.raises(MapError, match=r"map file .*bin.csv, line 3: not a text CSV file"):
        Maze.load(f)


def test_a_utf8_bom_is_not_part_of_the_header(tmp_path):
    f = _table(tmp_path, "a,tiny,1,1,0,2,2\n")
    f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())
    assert read_scenario_file(f)[0].name == "a"
