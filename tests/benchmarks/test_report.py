"""The report and the OMPL export, from a small synthetic results.csv with known answers."""

from __future__ import annotations

import csv
import json
import math
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from benchmarks.cli import main
from benchmarks.ompl_log import export_ompl_log
from benchmarks.plots import success_curve_figure
from benchmarks.report import (
    CLOCKS_NOTE,
    COLD_COLUMN,
    PAPER_SUCCESS_120S,
    STATUS_MEANINGS,
    _fmt_mean_std,
    bootstrap_median,
    build_report,
    follows_paper_protocol,
    success_at,
    wilson_interval,
    write_report,
)
from benchmarks.store import STATUSES, ResultStore, read_results
from ditree_envs.scenarios import TEST_ORDER

#: planner -> scenario -> (times to solution of the solved trials, path length); 10 trials each
SYNTH = {
    "rrt": {"Race": ([2.0, 4.0, 8.0, 50.0], 10.0), "XL3": ([30.0, 90.0], 40.0)},
    "ditree": {"Race": ([0.5, 0.7, 1.5, 2.0, 3.0, 6.0, 9.0, 20.0], 8.0),
               "XL3": ([5.0, 7.0, 12.0, 40.0, 100.0, 110.0], 30.0)},
}
TRIALS = 10
COLLISION = "collision at step 17 (t = 0.34 s) at [1.0, 2.0]"


def _row(planner: str, scenario: str, trial: int, **kw) -> dict:
    base = {"robot": "car", "planner": planner, "scenario": scenario, "trial": trial, "seed": 1000 + trial,
            "status": "failed", "success": False, "valid": None, "time_limit_s": 120.0,
            "plan_wall_s": 120.0, "trial_wall_s": 121.0, "params": json.dumps({"goal_bias": 0.05}),
            "iterations": 100, "tree_size": 50, "implementation": f"synthetic {planner}"}
    base.update(kw)
    return base


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("synthetic")
    with ResultStore(d) as store:
        store.record_run({"command_line": "synthetic", "machine": {"hostname": "testhost", "cpu": "test cpu",
                                                                   "packages": {"ditree": "0.1.0"}}})
        for planner, per in SYNTH.items():
            for scenario, (times, length) in per.items():
                for t in range(TRIALS):
                    if t < len(times):
                        row = _row(planner, scenario, t, status="solved", success=True, valid=True,
                                   time_to_solution_s=times[t], plan_wall_s=times[t], path_length_m=length,
                                   path_duration_s=length / 2, min_clearance_m=0.1 + 0.01 * t,
                                   smoothness=0.5, path_steps=int(length * 25), goal_distance_m=0.3)
                    elif planner == "ditree" and scenario == "XL3" and t == TRIALS - 1:
                        row = _row(planner, scenario, t, status="invalid", valid=False,
                                   time_to_solution_s=3.0, validation=COLLISION)
                    elif planner == "rrt" and scenario == "XL3" and t == TRIALS - 1:
                        row = _row(planner, scenario, t, status="crash", error="plan: RuntimeError: boom",
                                   plan_wall_s=None)
                    else:
                        row = _row(planner, scenario, t, status="timeout" if t % 2 else "failed")
                    store.append(row)
    return d


def _folder(d: Path, rows: list[dict], cold: dict[tuple[str, str, int], float] | None = None) -> Path:
    """A results folder holding ``rows``; with ``cold``, results.csv gains the cold-clock column."""
    d.mkdir(parents=True, exist_ok=True)
    with ResultStore(d) as store:
        store.record_run({"command_line": "synthetic", "machine": {"hostname": "testhost"}})
        for row in rows:
            store.append(row)
    if cold is not None:
        path = d / "results.csv"
        with path.open() as fh:
            reader = csv.DictReader(fh)
            fields, table = list(reader.fieldnames), list(reader)
        fields += [] if COLD_COLUMN in fields else [COLD_COLUMN]
        for r in table:
            value = cold.get((r["planner"], r["scenario"], int(r["trial"])))
            r[COLD_COLUMN] = "" if value is None else repr(value)
        with path.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fields)
            writer.writeheader()
            writer.writerows(table)
    return d


def _solved(planner: str, scenario: str, trial: int, t: float, **kw) -> dict:
    return _row(planner, scenario, trial, status="solved", success=True, valid=True, time_to_solution_s=t,
                plan_wall_s=t, path_length_m=10.0 + trial, path_duration_s=5.0, min_clearance_m=0.1,
                smoothness=0.5, path_steps=250, goal_distance_m=0.3, **kw)


def _section(report, words: str):
    return next(s for s in report.sections if words in s.title)


# --- statistics -------------------------------------------------------------------------------
def test_wilson_interval_matches_known_values():
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_bootstrap_median_and_success_at_budget():
    med, lo, hi = bootstrap_median([1.0, 2.0, 3.0, 4.0, 5.0])
    assert med == 3.0 and lo <= 3.0 <= hi and 1.0 <= lo and hi <= 5.0
    assert bootstrap_median([1.0, math.inf, math.inf])[0] == math.inf  # under half succeed
    assert bootstrap_median([1.0, 2.0, 3.0]) == bootstrap_median([1.0, 2.0, 3.0])  # deterministic
    rows = [{"success": True, "time_to_solution_s": t} for t in (0.5, 3.0, 50.0)]
    rows += [{"success": False, "time_to_solution_s": float("nan")}]
    assert [success_at(pd.DataFrame(rows), b) for b in (1, 5, 60)] == [0.25, 0.5, 0.75]


# --- the report -------------------------------------------------------------------------------
def test_report_tables_hold_the_known_numbers(results_dir):
    report = build_report(results_dir)
    md = report.markdown()
    # the paper's table: per scenario and planner, success and mean +- std over successes
    times = SYNTH["ditree"]["Race"][0]
    lo, hi = wilson_interval(len(times), TRIALS)
    cell = (f"{100 * len(times) / TRIALS:.0f}% ({100 * lo:.0f}–{100 * hi:.0f}) · "
            f"{np.mean(times):.2f} ± {np.std(times, ddof=1):.2f} s")
    assert cell in md
    assert "| Race |" in md and "| XL3 |" in md and "**Average**" in md
    # two scenarios are not the paper's protocol: its averages are not set beside them
    assert not any(line.startswith("| Paper") for line in md.splitlines())
    assert "shown only for a run of its protocol" in md and "Paper (120 s)" not in md
    # loud invalid and crash sections
    assert "INVALID SOLUTIONS" in md and "collision at step 17" in md
    assert "crashed trials" in md and "boom" in md
    # success at budgets, up to the 120 s limit: ditree solved 2 of 20 by 1 s, 14 by 120 s
    budgets = next(s.table for s in report.sections if "at a given budget" in s.title)
    assert budgets.headers == ["Planner", "1 s", "5 s", "10 s", "30 s", "60 s", "120 s"]
    assert budgets.rows[1] == ["ditree", "10.0%", "30.0%", "45.0%", "55.0%", "60.0%", "70.0%"]
    # length relative to rrt: 8/10 on Race, 30/40 on XL3, geometric mean sqrt(0.8 * 0.75)
    assert "| Race | 0.80 |" in md and "| XL3 | 0.75 |" in md
    assert f"{math.sqrt(0.8 * 0.75):.2f} (2 sc.)" in md
    # medians with failures as +inf: rrt solved under half on both scenarios
    rrt = next(x for x in md.splitlines() if x.startswith("| rrt | 20 |"))
    assert "| ∞ |" in rrt  # not "∞ [∞, ∞]": no finite bound to show
    ditree = next(x for x in md.splitlines() if x.startswith("| ditree | 20 |"))
    assert "| 16.0 [" in ditree  # 14 of 20 solved: the median (12 + 20) / 2 with its interval
    assert report.figures and all(png[:4] == b"\x89PNG" for png in report.figures.values())


def test_write_report_files_and_cli(results_dir, capsys):
    paths = write_report(results_dir, echo=False)
    assert paths["markdown"].read_text().startswith("# ditree-bench report")
    page = paths["html"].read_text()
    assert "<table>" in page and "data:image/png;base64," in page and "class='warn'" in page
    assert (results_dir / "figures" / "success_vs_time_car.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["report", str(results_dir)]) == 0
    out = capsys.readouterr().out
    assert "success rate and time to solution" in out and "per planner" in out
    assert main(["report", str(results_dir), "--reference", "ditree", "--no-html"]) == 0
    assert "path length relative to ditree" in capsys.readouterr().out


def test_results_reader_drops_torn_lines_and_duplicates(results_dir, tmp_path):
    text = (results_dir / "results.csv").read_text()
    lines = text.splitlines(keepends=True)
    f = tmp_path / "results.csv"
    f.write_text(text + lines[1] + lines[2][:17])  # a duplicate key and a torn tail
    rows = read_results(f)
    assert len(rows) == len(lines) - 1
    assert rows[0]["success"] is True and isinstance(rows[0]["trial"], int)
    assert math.isnan(rows[-1]["path_length_m"])


# --- OMPL export ------------------------------------------------------------------------------
def test_export_writes_one_ompl_log_per_scenario(results_dir, tmp_path, capsys):
    files = export_ompl_log(results_dir, tmp_path / "bench.log")
    assert sorted(f.name for f in files) == ["bench.Race.log", "bench.XL3.log"]
    text = (tmp_path / "bench.Race.log").read_text()
    assert text.startswith("ditree version 0.1.0\nExperiment ditree_car_Race\nRunning on testhost\n")
    assert "120 seconds per run" in text and "2 planners" in text and f"{TRIALS} runs" in text
    assert "goal_bias = 0.05" in text and text.rstrip().endswith(".")
    run_lines = [x for x in text.splitlines() if x.endswith("; ")]
    assert len(run_lines) == 2 * TRIALS
    assert main(["export", str(results_dir), "--ompl-log", str(tmp_path / "cli.log")]) == 0
    assert "cli.Race.log" in capsys.readouterr().out


def test_export_is_read_by_ompl_benchmark_statistics(results_dir, tmp_path):
    script = Path(sys.executable).with_name("ompl_benchmark_statistics")
    if not script.exists():
        pytest.skip("OMPL's ompl_benchmark_statistics is not installed")
    files = export_ompl_log(results_dir, tmp_path / "bench.log")
    db = tmp_path / "bench.db"
    subprocess.run([str(script), *map(str, files), "-d", str(db)], check=True, capture_output=True,
                   timeout=120)
    con = sqlite3.connect(db)
    try:
        assert con.execute("SELECT COUNT(*) FROM experiments").fetchone()[0] == 2
        names = {r[0] for r in con.execute("SELECT name FROM plannerConfigs")}
        assert names == {"rrt", "ditree"}
        solved = con.execute("SELECT SUM(solved), COUNT(*) FROM runs").fetchone()
        want = sum(len(t) for per in SYNTH.values() for t, _ in per.values())
        assert solved == (want, 4 * TRIALS)
        invalid = con.execute("SELECT COUNT(*) FROM runs WHERE correct_solution = 0").fetchone()[0]
        assert invalid == 1
    finally:
        con.close()


# --- what a person reads ----------------------------------------------------------------------
def test_paper_row_only_on_the_paper_protocol_and_for_the_robot_of_the_run(tmp_path):
    def protocol(robot: str, scenarios=TEST_ORDER, limit: float = 120.0) -> list[dict]:
        rows = [_solved(p, s, 0, 1.0, robot=robot, time_limit_s=limit) for p in ("rrt", "ditree")
                for s in scenarios]
        return rows + [_solved("mine", s, 0, 1.0, robot=robot, time_limit_s=limit) for s in scenarios[:3]]

    def paper_line(rows: list[dict], name: str) -> str | None:
        md = build_report(_folder(tmp_path / name, rows)).markdown()
        return next((x for x in md.splitlines() if x.startswith("| Paper (average, 120 s)")), None)

    for robot in ("car", "ant"):
        line = paper_line(protocol(robot), robot)
        assert line is not None, robot
        # this robot's numbers, under the planners that ran all 15 scenarios; "mine" ran 3 of them
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[1:] == [f"{PAPER_SUCCESS_120S[robot]['rrt']:.1f}%",
                             f"{PAPER_SUCCESS_120S[robot]['ditree']:.1f}%", "–"]
    assert PAPER_SUCCESS_120S["car"]["ditree"] != PAPER_SUCCESS_120S["ant"]["ditree"]
    assert paper_line(protocol("car", limit=5.0), "short_budget") is None
    assert paper_line(protocol("car", scenarios=TEST_ORDER[:14]), "fourteen") is None
    assert paper_line(protocol("car", scenarios=TEST_ORDER + ["ValXL"]), "plus_validation") is None
    assert not follows_paper_protocol(pd.DataFrame(protocol("car")[-3:]))
    assert follows_paper_protocol(pd.DataFrame(protocol("car")[:15]))


def test_a_single_value_has_no_spread(tmp_path):
    d = _folder(tmp_path / "one", [_solved("ditree", "Corridor", 0, 0.37),
                                   _row("rrt", "Corridor", 0, status="failed")])
    report = build_report(d)
    cells = [str(c) for s in report.sections if s.table is not None for r in s.table.rows for c in r]
    assert not [c for c in cells if "±" in c]  # one success: no "± 0.00" (time, length, clearance...)
    assert "100% (21–100) · 0.37 s" in report.markdown()
    per = _section(report, "per planner").table
    ditree = next(r for r in per.rows if r[0] == "ditree")
    assert ditree[4] == "0.37 s" and ditree[5] == "0.37"  # mean and median, neither with a spread
    # two values do show their spread
    d2 = _folder(tmp_path / "two", [_solved("ditree", "Corridor", t, x) for t, x in enumerate((0.3, 0.5))])
    assert "0.40 ± 0.14 s" in build_report(d2).markdown()


def test_per_trial_plots_are_thumbnails_linking_to_the_full_image(tmp_path):
    rows = [_solved("ditree", "Corridor", 0, 0.5), _solved("ditree", "Corridor", 1, 0.7),
            _row("rrt", "Race", 0, status="timeout")]
    d = _folder(tmp_path / "plots", rows)
    for rel in ("ditree/Corridor_000.png", "ditree/Corridor_001.png", "rrt/Race_000.png"):
        (d / "plots" / rel).parent.mkdir(parents=True, exist_ok=True)
        (d / "plots" / rel).write_bytes(b"\x89PNG\r\n\x1a\n")
    paths = write_report(d, echo=False)
    page = paths["html"].read_text()
    for rel in ("ditree/Corridor_000.png", "ditree/Corridor_001.png", "rrt/Race_000.png"):
        assert f"<a href='plots/{rel}'><img loading='lazy' src='plots/{rel}'" in page
    assert "Corridor #1: solved 0.70 s" in page and "Race #0: timeout" in page
    assert page.count("class='thumbs'") == 2  # one gallery per planner
    md = paths["markdown"].read_text()
    assert "- [Corridor #0: solved 0.50 s](plots/ditree/Corridor_000.png)" in md
    # without plots there is no such section
    assert "per-trial plots" not in build_report(_folder(tmp_path / "none", [_solved("rrt", "Race", 0, 1.0)])
                                                 ).markdown()


def test_every_status_is_explained_and_counted(results_dir):
    report = build_report(results_dir)
    outcomes = _section(report, "trial outcomes").table
    assert outcomes.headers == ["Status", "Meaning", "rrt", "ditree"]
    assert [r[0] for r in outcomes.rows] == list(STATUSES)
    assert set(STATUS_MEANINGS) == set(STATUSES)
    counts = {r[0]: r[2:] for r in outcomes.rows}
    # SYNTH: rrt solved 4 + 2, crashed 1; ditree solved 8 + 6, 1 invalid; the rest alternate failed/timeout
    assert counts["solved"] == [6, 14] and counts["invalid"] == [0, 1] and counts["crash"] == [1, 0]
    assert [a + b for a, b in zip(counts["failed"], counts["timeout"], strict=True)] == [13, 5]
    page = report.html()
    assert "budget" in STATUS_MEANINGS["failed"] and "hard-killed" in STATUS_MEANINGS["timeout"]
    for status, meaning in STATUS_MEANINGS.items():
        assert f"<td class='text'>{status}</td><td class='text'>{meaning}</td>" in page


def test_cold_time_column_when_the_results_have_it(tmp_path):
    rows = [_solved("ditree", "Corridor", t, x) for t, x in enumerate((0.2, 0.3, 0.4))]
    rows.append(_row("ditree", "Corridor", 3, status="failed"))
    cold = {("ditree", "Corridor", t): 3.0 + x for t, x in enumerate((0.2, 0.3, 0.4))}
    per = _section(build_report(_folder(tmp_path / "new", rows, cold)), "per planner").table
    col = per.headers.index("Median cold time [95 % CI]")
    assert per.headers[col - 1] == "Median time [95 % CI]"
    # medians over 4 trials with the failure as +inf: (0.3 + 0.4) / 2 planning, 3.35 cold
    assert per.rows[0][col - 1].startswith("0.35 [") and per.rows[0][col].startswith("3.35 [")
    assert per.note.startswith(CLOCKS_NOTE) and "planning after set-up" in CLOCKS_NOTE
    assert "every import and load counted" in CLOCKS_NOTE
    # an older folder without the column shows a dash and says why
    old = _section(build_report(_folder(tmp_path / "old", rows)), "per planner").table
    assert old.rows[0][col] == "—" and "Not recorded in this results folder" in old.note


def test_success_curves_that_coincide_stay_apart_and_the_axis_starts_at_the_first_solution():
    same = np.array([0.05, 0.07])
    curves = [("a", same, 2), ("b", same, 2), ("c", same, 2), ("d", np.array([]), 2)]
    fig = success_curve_figure(curves, 5.0, "t", paper=None)
    ax = fig.axes[0]
    lines = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
    assert [ln.get_label() for ln in lines] == ["a (2/2)", "b (2/2)", "c (2/2)", "d (0/2)"]
    assert len({ln.get_linestyle() for ln in lines}) == 4 and len({ln.get_marker() for ln in lines}) == 4
    assert len({ln.get_linewidth() for ln in lines}) == 4  # the one drawn first shows around the others
    lo, hi = ax.get_xlim()
    assert 0.03 < lo < 0.05 and hi == 5.0  # just below the earliest solution, not budget / 1000
    assert ax.get_ylim()[0] < 0 and ax.get_ylim()[1] > 100  # 0 % and 100 % clear of the frame
    # the paper's marks only when the caller passes them
    fig = success_curve_figure(curves[:1], 120.0, "t", paper={"a": 50.0})
    assert "paper, 120 s" in [ln.get_label() for ln in fig.axes[0].get_lines()]



def test_small_metrics_keep_two_significant_digits():
    # a smooth policy's action changes are ~1e-4: three fixed decimals printed them as 0.000 ± 0.000
    assert _fmt_mean_std(0.000214, 0.0000512, "") == "0.00021 ± 0.00005"
    assert _fmt_mean_std(0.097, 0.014, "") == "0.097 ± 0.014"
