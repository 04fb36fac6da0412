"""Cost over time: an anytime planner's ``cost_history`` from the trial to results.csv, the
DataFrame, the report's figure and table, and the OMPL log's progress properties.

This module doubles as a planner plugin (``--plugin <this file>``): the fake anytime planners
below drive straight to the goal and report improvements that end at that path's cost.
"""

from __future__ import annotations

import csv
import json
import math
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks import load_results
from benchmarks.cli import main
from benchmarks.cost_history import (
    MAX_ENTRIES,
    METRIC_UNITS,
    best_at,
    check_history,
    decode_history,
    encode_history,
    history_payload,
)
from benchmarks.cost_report import Run, curves
from benchmarks.ompl_log import PROGRESS_SAMPLES, export_ompl_log, progress_samples
from benchmarks.report import build_report
from benchmarks.store import COLUMNS, ResultStore, read_results
from planners.base import COST_METRICS, PlanResult, register_planner

PLUGIN = str(Path(__file__).resolve())


def _drive(problem):
    states, actions = [problem.start], []
    while not problem.goal_reached(states[-1][None])[0]:
        actions.append(np.array([10.0, 0.0]))
        states.append(problem.propagate(states[-1][None], actions[-1][None, None])[0, 1])
    return np.array(states), np.array(actions)


class FakeAnytime:
    """Finds the straight path, then "improves" it twice: costs 1.6, 1.3 and 1.0 times its own."""

    name = "fake-anytime"
    metric = "duration_s"
    factors = (1.6, 1.3, 1.0)

    def plan(self, problem, budget_s, seed):
        t0 = time.perf_counter()
        states, actions = _drive(problem)
        cost = len(actions) * problem.dt if self.metric == "duration_s" else problem.path_length(states)
        history = []
        for f in self.factors:
            history.append([time.perf_counter() - t0, f * cost])
            time.sleep(0.05)
        return PlanResult.solved(problem, states, actions, history[0][0], cost_history=self.history(history),
                                 cost_metric=self.metric)

    def history(self, history):
        return history


class FakeLength(FakeAnytime):
    name = "fake-length"
    metric = "length_m"
    factors = (1.5, 1.0)


class Backwards(FakeAnytime):
    """Its second improvement is dated before its first."""

    name = "fake-backwards"

    def history(self, history):
        history[1][0] = history[0][0] / 2
        return history


class Garbage(FakeAnytime):
    name = "fake-garbage"

    def history(self, history):
        return [["soon", "cheap"]]


class NoHistory(FakeAnytime):
    name = "fake-first-only"

    def history(self, history):
        return []


for _cls in (FakeAnytime, FakeLength, Backwards, Garbage, NoHistory):
    register_planner(_cls.name, _cls)

PLANNERS = ["fake-anytime", "fake-length", "fake-backwards", "fake-garbage", "fake-first-only"]


def _argv(out: Path, scenario_file: Path, planners=PLANNERS, trials: int = 1) -> list[str]:
    return ["run", "--planners", ",".join(planners), "--plugin", PLUGIN, "--scenario-file",
            str(scenario_file), "--trials", str(trials), "--time-limit", "2", "--grace", "1",
            "--workers", "1", "--out", str(out), "--no-progress"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, scenario_file) -> Path:
    out = tmp_path_factory.mktemp("anytime") / "out"
    assert main(_argv(out, scenario_file)) == 0
    return out


def _by_planner(out: Path) -> dict[str, dict]:
    return {r["planner"]: r for r in read_results(out)}


# --- end to end -------------------------------------------------------------------------------
def test_the_run_writes_the_history_columns(run_dir):
    with open(run_dir / "results.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert header == COLUMNS and {"cost_history", "cost_metric"} <= set(header)
    rows = _by_planner(run_dir)
    assert all(r["status"] == "solved" for r in rows.values()), rows
    good = rows["fake-anytime"]
    assert good["cost_metric"] == "duration_s" and " " not in good["cost_history"]
    history = json.loads(good["cost_history"])
    assert len(history) == 3 and [len(e) for e in history] == [2, 2, 2]
    assert history[0][0] == pytest.approx(good["time_to_solution_s"], rel=1e-5)
    assert history[-1][1] == pytest.approx(good["path_duration_s"], rel=1e-5)
    assert [c for _, c in history] == sorted((c for _, c in history), reverse=True)
    length = json.loads(rows["fake-length"]["cost_history"])
    assert rows["fake-length"]["cost_metric"] == "length_m"
    assert length[-1][1] == pytest.approx(rows["fake-length"]["path_length_m"], rel=1e-5)
    none = rows["fake-first-only"]
    assert (none["cost_history"], none["cost_metric"]) == ("", "")


def test_a_malformed_history_is_dropped_with_a_note_and_the_trial_kept(run_dir):
    rows = _by_planner(run_dir)
    for name, why in (("fake-backwards", "is before entry 0"), ("fake-garbage", "not a [t, cost] pair")):
        r = rows[name]
        assert (r["status"], r["success"], r["valid"]) == ("solved", True, True)
        assert (r["cost_history"], r["cost_metric"]) == ("", "")
        assert "cost_history dropped" in r["validation"] and why in r["validation"], r["validation"]
        assert r["validation"].startswith(rows["fake-first-only"]["validation"])  # the validator's note first


def test_load_results_parses_the_history(run_dir):
    df = load_results(run_dir).set_index("planner")
    history = df.loc["fake-anytime", "cost_history"]
    assert isinstance(history, list) and len(history) == 3
    assert all(isinstance(x, float) for e in history for x in e)
    assert df.loc["fake-first-only", "cost_history"] == [] and df.loc["fake-garbage", "cost_history"] == []
    assert df.loc["fake-length", "cost_metric"] == "length_m"
    assert df.loc["fake-first-only", "cost_metric"] == ""


def test_the_report_plots_each_metric_apart_and_tabulates_per_scenario(run_dir):
    report = build_report(run_dir)
    assert {"cost_vs_time_car_duration_s.png", "cost_vs_time_car_length_m.png"} <= set(report.figures)
    assert all(report.figures[f][:4] == b"\x89PNG" for f in report.figures)
    titles = [s.title for s in report.sections]
    assert "CarMaze: best path duration vs time" in titles and "CarMaze: best path length vs time" in titles
    table = next(s.table for s in report.sections
                 if s.title == "CarMaze: path duration over time per scenario")
    # a 2 s budget: no 10 s columns; one planner with a duration history (the dropped ones are not there)
    assert table.headers == ["Scenario", "Planner", "Solved", "First [s]", "Best @ budget",
                             "Best/first @ budget"]
    (row,) = table.rows
    assert row[:3] == ["Open", "fake-anytime", "1/1"]
    d = _by_planner(run_dir)["fake-anytime"]["path_duration_s"]
    assert row[3] == f"{1.6 * d:.2f}" and row[4] == f"{d:.2f}" and row[5] == "0.62"  # 1 / 1.6
    page = report.html()
    assert "best path duration vs time" in page and page.count("data:image/png;base64,") >= 3
    md = report.markdown()
    assert "![CarMaze: best path length vs time](figures/cost_vs_time_car_length_m.png)" in md


def test_the_ompl_log_carries_the_history_as_progress_properties(run_dir, tmp_path):
    (log,) = export_ompl_log(run_dir, tmp_path / "bench.log")
    text = log.read_text()
    assert text.count("2 progress properties for each run") == 2  # fake-anytime and fake-length only

    def block(planner: str) -> list[str]:
        return text.split(f"\n{planner}\n", 1)[1].split("\n.\n", 1)[0].splitlines()

    anytime = block("fake-anytime")
    i = anytime.index("2 progress properties for each run")
    assert anytime[i + 1: i + 4] == ["time REAL", "best cost REAL", "1 runs"]
    assert anytime[i - 1].endswith("; ")  # after the run measurements
    samples = [s.split(",") for s in anytime[i + 4].split(";")[:-1]]
    r = _by_planner(run_dir)["fake-anytime"]
    assert len(samples) == len(progress_samples(decode_history(r["cost_history"]), r["plan_wall_s"], 2.0))
    assert all(len(s) == 3 and s[2] == "" for s in samples)  # "t,cost," entries
    assert float(samples[0][0]) == pytest.approx(r["time_to_solution_s"], rel=1e-5)
    assert float(samples[-1][1]) == pytest.approx(r["path_duration_s"], rel=1e-5)
    assert "cost metric = duration_s" in anytime
    assert not [x for x in block("fake-first-only") if "progress properties" in x]


def test_the_progress_properties_load_into_ompls_database(run_dir, tmp_path):
    script = Path(sys.executable).with_name("ompl_benchmark_statistics")
    if not script.exists():
        pytest.skip("OMPL's ompl_benchmark_statistics is not installed")
    files = export_ompl_log(run_dir, tmp_path / "bench.log")
    db = tmp_path / "bench.db"
    done = subprocess.run([str(script), *map(str, files), "-d", str(db)], check=True, capture_output=True,
                          text=True, timeout=120)
    assert "duplicate" not in done.stdout
    rows = _by_planner(run_dir)
    want = sum(len(progress_samples(decode_history(rows[p]["cost_history"]), rows[p]["plan_wall_s"], 2.0))
               for p in ("fake-anytime", "fake-length"))
    con = sqlite3.connect(db)
    try:
        got = con.execute("SELECT COUNT(*), COUNT(DISTINCT runid) FROM progress").fetchone()
        assert got == (want, 2)
        best = con.execute("SELECT MIN(best_cost) FROM progress JOIN runs ON runs.id = progress.runid "
                           "JOIN plannerConfigs ON plannerConfigs.id = runs.plannerid "
                           "WHERE plannerConfigs.name = 'fake-anytime'").fetchone()[0]
        assert best == pytest.approx(rows["fake-anytime"]["path_duration_s"], rel=1e-5)
    finally:
        con.close()


def test_an_old_results_file_without_the_columns_is_upgraded_and_resumes(tmp_path, scenario_file, capsys):
    out = tmp_path / "old"
    out.mkdir()
    old = [c for c in COLUMNS if c not in ("cost_history", "cost_metric")]
    row = {c: "" for c in old} | {"robot": "car", "planner": "fake-anytime", "scenario": "Open", "trial": "0",
                                  "seed": "1", "status": "solved", "success": "True", "valid": "True",
                                  "time_to_solution_s": "0.5", "time_limit_s": "2"}
    (out / "results.csv").write_text(",".join(old) + "\n" + ",".join(row[c] for c in old) + "\n")
    assert not load_results(out)["cost_history"].iloc[0]  # an old file reads: no history
    assert main(_argv(out, scenario_file, ["fake-anytime"], trials=2)) == 0
    err = capsys.readouterr().err
    assert "added the columns ['cost_metric', 'cost_history']" in err and "1 of 2 trials already done" in err
    rows = read_results(out)
    assert [(r["trial"], r["cost_metric"]) for r in rows] == [(0, ""), (1, "duration_s")]  # only trial 1 ran
    assert rows[0]["time_to_solution_s"] == 0.5 and len(json.loads(rows[1]["cost_history"])) == 3
    assert any("best path duration vs time" in s.title for s in build_report(out).sections)


# --- the pieces -------------------------------------------------------------------------------
def test_the_metrics_are_the_planners_contract():
    assert set(METRIC_UNITS) == set(COST_METRICS)


def test_check_history_drops_what_is_malformed():
    good = [[0.5, 10.0], [0.5, 9.0], [2.0, 9.0]]
    assert check_history(good, "duration_s", 3.0, True) == (good, "duration_s", "")
    assert check_history([], "", 3.0, False) == ([], "", "")
    cases = {"not finite": [[0.5, float("nan")]], "negative cost": [[0.5, -1.0]],
             "outside [0, 3] s": [[3.5, 1.0]], "before entry 0": [[1.0, 2.0], [0.9, 1.0]],
             "above entry 0's": [[1.0, 2.0], [1.1, 2.5]]}
    for why, history in cases.items():
        kept, metric, note = check_history(history, "duration_s", 3.0, True)
        assert (kept, metric) == ([], "") and note.startswith("cost_history dropped") and why in note, note
    assert "unknown cost_metric 'energy'" in check_history(good, "energy", 3.0, True)[2]
    assert "claims no solution" in check_history(good, "duration_s", 3.0, False)[2]
    note = check_history("entry 0 is bad", "duration_s", 3.0, True)[2]
    assert note == "cost_history dropped: entry 0 is bad"
    long = [[i * 1e-3, 100.0 - i * 1e-3] for i in range(3 * MAX_ENTRIES)]
    kept, _, note = check_history(long, "length_m", 10.0, True)
    assert len(kept) == MAX_ENTRIES and kept[0] == long[0] and kept[-1] == long[-1] and "thinned" in note


def test_the_history_payload_and_cell_round_trip():
    assert history_payload(np.array([[0.1, 2.0], [0.2, 1.5]])) == [[0.1, 2.0], [0.2, 1.5]]
    assert history_payload(None) == [] and "not a list" in history_payload(3.0)
    cell = encode_history([[0.123456789, 12.3456789], [1.0, 12.0]])
    assert cell == "[[0.123457,12.3457],[1,12]]"
    assert decode_history(cell) == [[0.123457, 12.3457], [1.0, 12.0]]
    assert encode_history([]) == "" and decode_history("") == [] and decode_history("{oops") == []
    assert best_at([[1.0, 5.0], [3.0, 4.0]], 0.5) != best_at([[1.0, 5.0]], 0.5)  # nan before the first
    assert best_at([[1.0, 5.0], [3.0, 4.0]], 3.0) == 4.0 and best_at([[1.0, 5.0], [3.0, 4.0]], 2.9) == 5.0


def test_the_table_and_the_curves_hold_the_known_numbers(tmp_path):
    def row(planner, scenario, trial, history, limit=60.0):
        return {"robot": "car", "planner": planner, "scenario": scenario, "trial": trial, "status": "solved",
                "success": True, "valid": True, "time_to_solution_s": history[0][0], "time_limit_s": limit,
                "cost_metric": "duration_s", "cost_history": encode_history(history)}

    rows = [row("any", "Race", 0, [[1.0, 10.0], [5.0, 5.0]]),
            row("any", "Race", 1, [[2.0, 20.0], [20.0, 10.0]]),
            row("any", "XL3", 0, [[1.0, 100.0], [30.0, 50.0]]),
            {"robot": "car", "planner": "any", "scenario": "XL3", "trial": 1, "status": "failed",
             "success": False, "time_limit_s": 60.0},
            row("other", "Race", 0, [[4.0, 12.0]]), row("other", "XL3", 0, [[3.0, 60.0], [70.0, 1.0]])]
    with ResultStore(tmp_path) as store:
        for r in rows:
            store.append(r)
    report = build_report(tmp_path)
    table = next(s.table for s in report.sections if "over time per scenario" in s.title)
    assert table.headers[3:] == ["First [s]", "Best @ 10 s", "Best @ budget", "Best/first @ 10 s",
                                 "Best/first @ budget"]
    body = {(r[0], r[1]): r[2:] for r in table.rows}
    assert body[("Race", "any")] == ["2/2", "15.00", "12.50", "**7.50**", "0.75", "0.50"]
    assert body[("Race", "other")] == ["1/1", "12.00", "12.00", "12.00", "1.00", "1.00"]
    assert body[("XL3", "any")] == ["1/2", "100.00", "100.00", "**50.00**", "1.00", "0.50"]
    # "other"'s improvement at 70 s is after its 60 s budget: not counted
    assert body[("XL3", "other")] == ["1/1", "60.00", "60.00", "60.00", "1.00", "1.00"]
    assert body[("**All scenarios**", "any")][0] == "3/4" and body[("**All scenarios**", "any")][-1] == "0.50"
    # the curves: normalised by the scenario's median first cost (Race 11, XL3 80) over both planners
    runs = {"any": [Run("Race", [[1.0, 10.0], [5.0, 5.0]], 60.0), Run("XL3", [[1.0, 100.0]], 60.0)],
            "other": [Run("Race", [[4.0, 12.0]], 60.0), Run("XL3", [[3.0, 60.0]], 60.0)]}
    (a, o), normalised = curves(runs, {"any": 3, "other": 2}, ["any", "other"], 60.0)
    assert normalised and a.n == 3 and o.n == 2
    late = -1  # at 60 s
    assert a.solved[late] == 2 and a.median[late] == pytest.approx((5 / 11 + 100 / 80) / 2)
    assert o.median[late] == pytest.approx((12 / 11 + 60 / 80) / 2)
    early = int(np.searchsorted(a.t, 2.0))
    assert o.solved[early] == 0 and math.isnan(o.median[early]) and a.solved[early] == 2


def test_progress_samples_follow_the_step_function():
    samples = progress_samples([[0.25, 10.0], [0.81, 6.0]], 2.0, 2.0)
    times = [t for t, _ in samples]
    assert times == sorted(set(times)) and times[0] == 0.25 and times[-1] == pytest.approx(2.0)
    assert dict(samples)[0.81] == 6.0 and dict(samples)[0.8] == 10.0 and dict(samples)[0.82] == 6.0
    assert len(samples) == 2 + round((2.0 - 0.25) / (2.0 / PROGRESS_SAMPLES))  # the two, then every 0.02 s
    assert progress_samples([], 2.0, 2.0) == []
