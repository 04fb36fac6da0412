"""benchmarks.profile_ditree: the per-phase profile and interleaved variants (a tuning tool, so it
must refuse test maps)."""

from __future__ import annotations

import pytest

from benchmarks.profile_ditree import PHASES, main, paired_ratio, profile_variants, summarise
from ditree_envs.scenarios import read_scenario_file


def test_variants_are_profiled_on_the_same_trials(scenario_file):
    scenarios = read_scenario_file(scenario_file)
    out = profile_variants("car", {"d": ("ditree", {}), "u": ("rrt-uniform", {})}, scenarios, 2, 10.0)
    (dprof, dtrials), (uprof, utrials) = out["d"], out["u"]
    assert [t["seed"] for t in dtrials] == [t["seed"] for t in utrials] and len(dtrials) == 2
    for t in dtrials + utrials:
        assert t["solved"] and t["valid"] and t["length_m"] > 7
        leaf = sum(v for k, v in t["phases"].items() if k != "other")
        assert 0 < leaf <= t["planning_s"] * 1.05 + 1e-3  # the leaves are inside the planning time
    # the learned planner spends time in the network and the local maps; the uniform one never does
    assert dprof.calls["network"] > 0 and dprof.rows["local_map"] > 0
    assert uprof.calls.get("network", 0) == 0 and uprof.calls["propagation"] > 0
    assert dtrials[0]["uniform_rows"] is not None  # the car's adaptive proposal counts its rows
    text = summarise(dprof, dtrials)
    assert all(p in text for p in PHASES) and "2 trials, 2 solved" in text
    g, m = paired_ratio(dtrials, dtrials)
    assert g == pytest.approx(1.0) and m == pytest.approx(1.0)


def test_it_refuses_test_maps(tmp_path, capsys):
    f = tmp_path / "t.csv"
    f.write_text("scenario_name,maze_name,start_row,start_col,start_deg,goal_row,goal_col\n"
                 "MyRace,Race_Track,7,3,0,7,20\n")
    with pytest.raises(SystemExit) as exc:
        main(["--no-builtin", "--scenario-file", str(f), "--seeds", "1"])
    assert exc.value.code == 2
    assert "['MyRace'] are on test maps" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--variant", "nolabel"])
