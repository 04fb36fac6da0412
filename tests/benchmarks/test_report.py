"""The report and the OMPL export, from a small synthetic results.csv with known answers."""

from __future__ import annotations

import json
import math
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.ompl_log import export_ompl_log
from benchmarks.report import (
    PAPER_SUCCESS_120S,
    bootstrap_median,
    build_report,
    success_at,
    wilson_interval,
    write_report,
)
from benchmarks.store import ResultStore, read_results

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
    assert [success_at(rows, b) for b in (1, 5, 60)] == [0.25, 0.5, 0.75]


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
    # the paper's averages where the planner names match
    paper = next(line for line in md.splitlines() if line.startswith("| Paper"))
    for planner in ("rrt", "ditree"):
        assert f"{PAPER_SUCCESS_120S['car'][planner]:.1f}%" in paper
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
    assert "∞ [" in rrt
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
