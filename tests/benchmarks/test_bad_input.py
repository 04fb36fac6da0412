"""The results store survives damage: a row torn in a multi-line field, NUL blocks, cells that do
not parse. Rows after the damage are kept, the lost trials run again, and a warning says which
lines were dropped. And the run command's bad input stops it before any trial."""

from __future__ import annotations

import warnings

import pytest

from benchmarks.cli import main
from benchmarks.store import RESULTS_FILE, ResultStore, StoreError, StoreWarning, read_results


def _row(trial: int, **kw) -> dict:
    return {"robot": "car", "planner": "rrt", "scenario": "Race", "trial": trial, "seed": trial,
            "status": "solved", "success": True, "time_to_solution_s": 0.5 + trial, **kw}


def _store_with(tmp_path, rows) -> bytes:
    with ResultStore(tmp_path) as store:
        for r in rows:
            store.append(r)
    return (tmp_path / RESULTS_FILE).read_bytes()


def _trials(rows) -> list[int]:
    return [r["trial"] for r in rows]


CRASH = _row(1, status="crash", success=False,
             error='Traceback (most recent call last):\n  File "x.py", line 3\nValueError: "boom"')


def test_a_multiline_crash_row_round_trips(tmp_path):
    _store_with(tmp_path, [_row(0), CRASH, _row(2)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rows = read_results(tmp_path)
    assert _trials(rows) == [0, 1, 2] and rows[1]["error"] == CRASH["error"]


def test_a_row_torn_inside_a_multiline_field_does_not_swallow_the_next_row(tmp_path):
    data = _store_with(tmp_path, [_row(0), CRASH])
    torn = data[:data.index(b"line 3") + len(b"line 3\n")]  # killed mid-field, right after a newline
    (tmp_path / RESULTS_FILE).write_bytes(torn)
    with pytest.warns(StoreWarning, match=r"cut off a torn or garbled tail: lines 3-4 \(a wrong number "
                                          r"of fields\); .* runs them again"):
        store = ResultStore(tmp_path)
        store.open()
    assert store.done == {("car", "rrt", "Race", 0)}  # trial 1 runs again
    store.append(_row(2))
    store.append(CRASH)
    store.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the tail was cut: nothing left to warn about
        assert _trials(read_results(tmp_path)) == [0, 2, 1]


def test_damage_in_the_middle_is_skipped_and_the_rows_after_it_kept(tmp_path):
    data = _store_with(tmp_path, [_row(0), CRASH, _row(2)])
    lines = data.split(b"\n")
    # an older version appended after a torn row: the crash row lost its end, row 2 follows
    damaged = b"\n".join(lines[:4]) + b"\n" + b"\n".join(lines[5:])
    (tmp_path / RESULTS_FILE).write_bytes(damaged)
    with pytest.warns(StoreWarning, match=r"skipped damaged lines: lines 3-4 "):
        rows = read_results(tmp_path)
    assert _trials(rows) == [0, 2]


@pytest.mark.parametrize("where, kept", [("row", [0, 2]), ("tail", [0, 1, 2]), ("whole rows", [0])])
def test_a_nul_block_creates_no_key(tmp_path, where, kept):
    data = _store_with(tmp_path, [_row(0), _row(1), _row(2)])
    start = data.index(b"car,rrt,Race,1")
    if where == "row":      # part of row 1 overwritten, the newline kept
        data = data[:start] + b"\0" * 10 + data[start + 10:]
    elif where == "tail":   # the file grew but its last blocks were never written
        data = data + b"\0" * 4096
    else:                   # rows 1 and 2 replaced, newlines and all
        data = data[:start] + b"\0" * (len(data) - start - 1) + b"\n"
    (tmp_path / RESULTS_FILE).write_bytes(data)
    with pytest.warns(StoreWarning, match="NUL bytes|no final newline"):
        rows = read_results(tmp_path)
    assert _trials(rows) == kept
    with pytest.warns(StoreWarning):
        with ResultStore(tmp_path) as store:
            assert store.done == {("car", "rrt", "Race", t) for t in kept}


def test_a_cell_that_is_not_a_number_skips_its_row(tmp_path):
    data = _store_with(tmp_path, [_row(0), _row(1), _row(2)])
    data = data.replace(b",1.5,", b",abc,")  # trial 1's time_to_solution_s
    (tmp_path / RESULTS_FILE).write_bytes(data)
    with pytest.warns(StoreWarning, match=r"line 3 \(time_to_solution_s is not a number\)"):
        assert _trials(read_results(tmp_path)) == [0, 2]
    torn = data[:data.index(b"car,rrt,Race,2") + 20]  # and a torn row right after it
    (tmp_path / RESULTS_FILE).write_bytes(torn)
    with pytest.warns(StoreWarning, match=r"lines 3-4 \(time_to_solution_s is not a number; no final "
                                          r"newline\)"):
        assert _trials(read_results(tmp_path)) == [0]
    (tmp_path / RESULTS_FILE).write_bytes(data)
    with pytest.warns(StoreWarning, match="skipped damaged lines"):
        with ResultStore(tmp_path) as store:
            assert ("car", "rrt", "Race", 1) not in store.done
            store.append(_row(1))
    with pytest.warns(StoreWarning):
        assert sorted(_trials(read_results(tmp_path))) == [0, 1, 2]


def test_a_file_with_no_header_is_not_taken_over(tmp_path):
    (tmp_path / RESULTS_FILE).write_bytes(b"\0" * 100 + b"\n")
    with pytest.raises(StoreError, match="holds no CSV header"):
        ResultStore(tmp_path).open()
    assert (tmp_path / RESULTS_FILE).read_bytes() == b"\0" * 100 + b"\n"


# --- the run command: bad input stops it before any trial ---------------------------------------
def _scenario_file(tmp_path) -> str:
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "open.csv").write_text("1,1,1,1,1,1\n1,0,0,0,0,1\n1,0,0,0,0,1\n1,1,1,1,1,1\n")
    f = tmp_path / "mine.csv"
    f.write_text("scenario_name,maze_name,start_row,start_col,start_deg,goal_row,goal_col\n"
                 "Open,open,1,1,0,2,4\n")
    return str(f)


def _usage_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("flag, value", [("--time-limit", "inf"), ("--time-limit", "3e9"),
                                         ("--time-limit", "nan"), ("--time-limit", "0"),
                                         ("--grace", "nan"), ("--grace", "inf"), ("--grace", "-1"),
                                         ("--grace", "2e6")])
def test_durations_that_signal_alarm_cannot_take_are_usage_errors(tmp_path, capsys, flag, value):
    err = _usage_error([flag, value, "--out", str(tmp_path / "o")], capsys)
    assert f"error: {flag} must be " in err and " seconds and at most 1000000 (about 11.6 days)" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("param, msg", [
    ("rrt.goal_bias=abc", "goal_bias must be a number, got 'abc'"),
    ("rrt.goal_bias=5", r"goal_bias must be in [0, 1], got 5"),
    ("rrt.heading_weight=NaN", "heading_weight must be a finite number, got nan"),
    ("rrt.no_such=1", "no_such"),
])
def test_a_bad_param_stops_the_run_before_any_trial(tmp_path, capsys, param, msg):
    out = tmp_path / "o"
    err = _usage_error(["--planners", "rrt", "--param", param, "--scenario-file", _scenario_file(tmp_path),
                        "--out", str(out)], capsys)
    assert "error: planner 'rrt' cannot be built with params" in err and msg in err
    assert not (out / "results.csv").exists()


def test_a_setting_the_robot_cannot_take_stops_the_run_before_any_trial(tmp_path, capsys):
    """headroom needs actuator limits, which the ant does not declare: one error up front, not a
    crashed row per trial."""
    out = tmp_path / "o"
    err = _usage_error(["--robot", "ant", "--planners", "rrt-uniform", "--param", "rrt-uniform.headroom=0.1",
                        "--scenarios", "ValSmall", "--out", str(out)], capsys)
    assert "error: planner 'rrt-uniform' cannot be built with params {'headroom': 0.1}" in err
    assert "robot 'ant' declares none" in err
    assert not out.exists()


def test_check_planner_passes_the_car_and_calls_a_planners_own_check():
    from planners.base import check_planner, make_planner

    check_planner(make_planner("ditree", headroom=0.1), "car")   # the car has actuator limits
    seen = []

    class Custom:
        name = "custom"

        def check_robot(self, robot):
            seen.append(robot)
            raise ValueError("not for this robot")

    with pytest.raises(ValueError, match="not for this robot"):
        check_planner(Custom(), "point")
    assert seen == ["point"]


def test_a_bad_param_of_a_default_planner_is_not_skipped_quietly(tmp_path, capsys, monkeypatch):
    import benchmarks.cli as cli
    monkeypatch.setattr(cli, "DEFAULT_PLANNERS", ("rrt", "rrt-uniform"))
    err = _usage_error(["--param", "rrt.goal_bias=-1", "--scenario-file", _scenario_file(tmp_path),
                        "--out", str(tmp_path / "o")], capsys)
    assert "planner 'rrt' cannot be built" in err and "goal_bias must be in [0, 1], got -1" in err


def test_out_pointing_at_a_file_is_a_usage_error(tmp_path, capsys):
    f = tmp_path / "taken"
    f.write_text("x")
    err = _usage_error(["--planners", "rrt", "--scenario-file", _scenario_file(tmp_path),
                        "--out", str(f)], capsys)
    assert f"error: --out {f} is a file; give a folder" in err


def test_top_level_help_lists_the_run_options(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--time-limit", "--scenario-file", "--param", "--grace", "--out", "report"):
        assert flag in out


def test_report_reads_a_damaged_results_file_and_says_what_it_dropped(tmp_path, capsys):
    data = _store_with(tmp_path, [_row(0), _row(1, path_length_m=3.0), _row(2)])
    data = data.replace(b",0.5,", b",abc,") + b"\0" * 64
    (tmp_path / RESULTS_FILE).write_bytes(data)
    assert main(["report", str(tmp_path), "--no-html"]) == 0
    err = capsys.readouterr().err
    assert "ditree-bench report: warning:" in err and "line 2 (time_to_solution_s is not a number)" in err
    assert "line 5 (no final newline)" in err
