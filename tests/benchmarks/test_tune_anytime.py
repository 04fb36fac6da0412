"""benchmarks.tune_anytime: best cost at fixed times from cost histories, and test maps refused."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from benchmarks.tune_anytime import best_at, main, summarise

TEST_TABLE = Path(__file__).resolve().parents[2] / "ditree_envs/assets/scenarios/test_scenarios_car.csv"


def test_best_cost_at_a_time_is_the_last_improvement_before_it():
    h = [[0.5, 10.0], [2.0, 8.0], [7.0, 6.5]]
    assert math.isnan(best_at(h, 0.4))
    assert best_at(h, 0.5) == 10.0 and best_at(h, 6.9) == 8.0 and best_at(h, 60) == 6.5
    assert math.isnan(best_at([], 60))


def test_summary_counts_unsolved_trials_as_missing():
    rows = [{"scenario": "ValSmall", "tts": 0.5, "history": [[0.5, 10.0], [2.0, 8.0]]},
            {"scenario": "ValSmall", "tts": float("nan"), "history": []}]
    lines = summarise(rows, [1.0, 10.0], 10.0)
    assert "1/2" in lines[1] and "10.00" in lines[1] and "8.00" in lines[1]
    assert "sum of best cost at 10 s: 8.00 (1 trial(s) without a solution)" in lines[-1]
    assert "median best/first: 0.80" in lines[-1]


def test_test_maps_are_refused(capsys):
    with pytest.raises(SystemExit):
        main(["--variant", "x=ditree-sst", "--no-builtin", "--scenario-file",
              str(TEST_TABLE)])
    assert "are on test maps" in capsys.readouterr().err
