"""The two clocks and the load allowance: planning time, cold time, and a slow prepare() that must
never cost a trial its budget.

This module doubles as a planner plugin (``--plugin <this file>``) for the trial processes.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks.runner import BenchConfig, run_benchmark
from benchmarks.store import read_results
from ditree_envs.scenarios import read_scenario_file
from planners.base import PlanResult, prepare_planner, register_planner

PLUGIN = str(Path(__file__).resolve())
LOAD_S = 2.5  # longer than budget + grace below


class SlowLoad:
    """Loads for LOAD_S seconds in prepare(), then drives straight to the goal (0.2 s of planning)."""

    name = "clock-slow-load"

    def __init__(self):
        self.loaded = False

    def prepare(self, problem) -> None:
        time.sleep(LOAD_S)
        # The drive is built here, outside both the budget and the kill clock: its cost (first
        # CasADi calls) varies a lot with machine load, and only the 0.2 s in plan() is planning.
        states, actions = [problem.start], []
        while not problem.goal_reached(states[-1][None])[0]:
            actions.append(np.array([10.0, 0.0]))
            states.append(problem.propagate(states[-1][None], actions[-1][None, None])[0, 1])
        self.drive = np.array(states), np.array(actions)
        self.loaded = True

    def plan(self, problem, budget_s, seed):
        if not self.loaded:
            self.prepare(problem)
        t0 = time.perf_counter()
        time.sleep(0.2)
        states, actions = self.drive
        return PlanResult.solved(problem, states, actions, time.perf_counter() - t0,
                                 extra={"policy_load_s": LOAD_S})


register_planner("clock-slow-load", SlowLoad)


@pytest.fixture(scope="module")
def scenarios(scenario_file):
    return read_scenario_file(scenario_file)


def test_a_slow_load_gets_its_own_allowance_and_both_clocks_are_recorded(tmp_path, scenarios):
    cfg = BenchConfig(robot="car", planners=["clock-slow-load"], scenarios=scenarios, trials=1,
                      time_limit_s=1.0, grace_s=0.5, out_dir=tmp_path / "out", plugins=(PLUGIN,))
    counts = run_benchmark(cfg, progress=False)
    assert counts == {"solved": 1}, counts  # not hard-killed: the load ran before the kill clock
    (row,) = read_results(tmp_path / "out")
    tts, cold = row["time_to_solution_s"], row["cold_time_to_solution_s"]
    assert 0.2 <= tts < 1.0
    assert row["prepare_s"] >= LOAD_S and row["policy_load_s"] == LOAD_S
    # cold: process launch, imports, problem, the load, then planning
    assert row["cold_setup_s"] > row["prepare_s"]
    assert cold == pytest.approx(row["cold_setup_s"] + tts)
    assert cold < row["trial_wall_s"]


def test_prepare_planner_is_optional():
    class NoPrepare:
        name = "x"

    assert prepare_planner(NoPrepare(), None) == 0.0
    p = SlowLoad()
    p.prepare = lambda problem: None
    assert prepare_planner(p, None) < 0.1


def test_a_folder_from_before_the_cold_clock_is_upgraded_and_resumes(tmp_path):
    from benchmarks.store import COLUMNS, ResultStore, StoreWarning

    old = [c for c in COLUMNS if c not in ("cold_time_to_solution_s", "cold_setup_s", "prepare_s",
                                           "policy_load_s")]
    row = {c: "" for c in old} | {"robot": "car", "planner": "rrt", "scenario": "Race", "trial": "0",
                                  "seed": "1", "status": "solved", "success": "True",
                                  "time_to_solution_s": "1.5"}
    (tmp_path / "results.csv").write_text(",".join(old) + "\n" + ",".join(row[c] for c in old) + "\n")
    with pytest.warns(StoreWarning, match="older ditree; added the columns"):
        store = ResultStore(tmp_path)
        store.open()
    store.close()
    with open(tmp_path / "results.csv") as f:
        assert f.readline().strip().split(",") == COLUMNS
    (r,) = read_results(tmp_path)
    assert r["time_to_solution_s"] == 1.5 and r["status"] == "solved"
    assert r["cold_time_to_solution_s"] != r["cold_time_to_solution_s"]  # empty: nan
    with ResultStore(tmp_path) as again:  # current now: no second upgrade, the trial is done
        assert ("car", "rrt", "Race", 0) in again.done


def test_report_finds_the_plot_of_a_scenario_name_with_odd_characters(tmp_path, scenarios):
    """The harness writes plots under a sanitised stem; the report must look them up the same way."""
    import dataclasses

    from benchmarks.report import build_report

    odd = [dataclasses.replace(scenarios[0], name="open map #1")]
    cfg = BenchConfig(robot="car", planners=["clock-slow-load"], scenarios=odd, trials=1, time_limit_s=5.0,
                      out_dir=tmp_path / "out", plugins=(PLUGIN,), plot=True)
    assert run_benchmark(cfg, progress=False) == {"solved": 1}
    assert (tmp_path / "out" / "plots" / "clock-slow-load" / "open_map__1_000.png").is_file()
    html = build_report(tmp_path / "out").html()
    assert "open_map__1_000.png" in html
