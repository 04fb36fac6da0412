"""benchmarks.load_results: a results folder as a typed pandas DataFrame."""

from __future__ import annotations

import json
import math

import pandas as pd
import pytest

from benchmarks import load_results
from benchmarks.store import COLUMNS, ResultStore, StoreWarning

SOLVED = {"robot": "car", "planner": "rrt", "scenario": "Corridor", "trial": 0, "seed": 11,
          "status": "solved", "success": True, "valid": True, "time_to_solution_s": 0.5,
          "cold_time_to_solution_s": 1.25, "iterations": 120, "tree_size": 80, "path_steps": 40,
          "params": json.dumps({"goal_bias": 0.15}), "extra": json.dumps({"nodes_added": 80})}
FAILED = {"robot": "car", "planner": "rrt", "scenario": "Corridor", "trial": 1, "seed": 12,
          "status": "failed", "success": False, "valid": None, "iterations": 900,
          "params": json.dumps({"goal_bias": 0.15})}


@pytest.fixture()
def folder(tmp_path):
    with ResultStore(tmp_path) as store:
        store.append(SOLVED)
        store.append(FAILED)
    return tmp_path


def test_columns_are_typed(folder):
    df = load_results(folder)
    assert list(df.columns) == COLUMNS
    assert len(df) == 2
    assert df["success"].dtype == "boolean" and df["valid"].dtype == "boolean"
    assert df["success"].tolist() == [True, False]
    assert bool(df["valid"].iloc[0]) and df["valid"].isna().tolist() == [False, True]
    for col in ("trial", "seed", "iterations", "tree_size", "path_steps"):
        assert df[col].dtype == "Int64", col
    assert df["tree_size"].isna().tolist() == [False, True]
    for col in ("time_to_solution_s", "cold_time_to_solution_s", "time_limit_s", "peak_rss_mb"):
        assert df[col].dtype == "float64", col
    assert df["time_to_solution_s"].iloc[0] == 0.5 and math.isnan(df["time_to_solution_s"].iloc[1])
    assert df["planner"].tolist() == ["rrt", "rrt"] and df["error"].tolist() == ["", ""]


def test_params_and_extra_are_dicts(folder):
    df = load_results(folder / "results.csv")
    assert df["params"].tolist() == [{"goal_bias": 0.15}, {"goal_bias": 0.15}]
    assert df["extra"].tolist() == [{"nodes_added": 80}, {}]


def test_groupby_works_on_the_typed_columns(folder):
    rate = load_results(folder).groupby("planner")["success"].mean()
    assert rate["rrt"] == pytest.approx(0.5)


def test_damaged_lines_are_skipped_with_a_warning(folder):
    with open(folder / "results.csv", "a") as fh:
        fh.write("car,rrt,Corridor,not-a-trial\n")
    with pytest.warns(StoreWarning):
        df = load_results(folder)
    assert df["trial"].tolist() == [0, 1]


def test_an_empty_folder_gives_an_empty_frame_with_every_column(tmp_path):
    (tmp_path / "results.csv").write_text(",".join(COLUMNS) + "\n")
    df = load_results(tmp_path)
    assert df.empty and list(df.columns) == COLUMNS
    assert df["success"].dtype == "boolean" and df["trial"].dtype == "Int64"


def test_a_missing_folder_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_results(tmp_path / "nowhere")


def test_the_shipped_car_results_load():
    from pathlib import Path
    df = load_results(Path(__file__).resolve().parents[2] / "docs" / "results" / "car")
    assert isinstance(df, pd.DataFrame) and len(df) > 0
    assert set(df["status"]) <= {"solved", "failed", "timeout", "late", "invalid", "crash"}
    assert df.loc[df["success"].fillna(False), "time_to_solution_s"].notna().all()
