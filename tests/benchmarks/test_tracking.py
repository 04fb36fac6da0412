"""Executing planned car paths on perturbed cars, and ``ditree-bench track`` on a results folder."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.store import ResultStore
from benchmarks.track_car import execute, make_controller, path_deviation
from benchmarks.tracking import (
    TRACK_FILE,
    TrackConfig,
    TrackError,
    load_tracking,
    resolve_controllers,
    run_tracking,
)
from ditree_envs.car import dynamics
from ditree_envs.car.env import CarMazeEnv
from ditree_envs.car.perturbed import CarPerturbation
from planners.base import PlanResult, register_planner

GRID = [[1] * 12] + [[1] + [0] * 10 + [1]] * 3 + [[1] * 12]  # conftest's OPEN_MAP
PLUGIN = str(Path(__file__).resolve())


def open_problem(heading_deg: float = 0.0):
    env = CarMazeEnv(maze_map=GRID, start_cell=(2, 1), start_heading_deg=heading_deg, goal_cell=(2, 9))
    env.reset(seed=0)
    return env.unwrapped.planning_problem()


def weave(problem, steps: int = 400, ramp_steps: int = 10):
    """A feasible plan that speeds up to about 2.7 m/s (full throttle rate for ``ramp_steps``
    steps) and weaves +-1 m along the corridor to the goal (the 1:43 car turns at
    C2 * v * delta, 15.5 * v * delta rad/s: small steering only)."""
    t = np.arange(steps) * dynamics.DT
    actions = np.column_stack([np.where(np.arange(steps) < ramp_steps, 2.0, 0.0), 0.04 * np.cos(2.0 * t)])
    states = problem.propagate(problem.start[None], actions[None])[0]
    k = int(np.argmax(problem.goal_reached(states)))
    assert k > 0 and problem.is_valid(states[: k + 1]).all()
    return states[: k + 1], actions[:k]


def test_level_zero_reproduces_the_plan_exactly():
    problem = open_problem()
    states, actions = weave(problem)
    for name in ("open-loop", "mpc"):
        plant = CarPerturbation().scaled(0.0).sample(7)
        ex = execute(problem, states, actions, plant, make_controller(name))
        assert ex.reached and not ex.collided
        np.testing.assert_array_equal(ex.states, states)
        assert ex.deviation_m.max() < 1e-9


def test_the_tracker_beats_open_loop_on_perturbed_cars():
    problem = open_problem()
    states, actions = weave(problem)
    for seed in range(3):
        runs = {c: execute(problem, states, actions, CarPerturbation().sample(seed), make_controller(c))
                for c in ("open-loop", "mpc")}
        assert runs["mpc"].reached and not runs["mpc"].collided
        assert runs["mpc"].deviation_m.mean() < 0.5 * runs["open-loop"].deviation_m.mean()
        assert runs["mpc"].deviation_m.max() < 0.15


def test_a_path_through_a_wall_is_reported_collided():
    problem = open_problem(heading_deg=90.0)
    actions = np.tile([5.0, 0.0], (300, 1))  # full throttle, facing the side wall
    states = problem.propagate(problem.start[None], actions[None])[0]
    plant = CarPerturbation().scaled(0.0).sample(0)
    ex = execute(problem, states, actions, plant, make_controller("open-loop"))
    assert ex.collided and not ex.reached
    assert np.isfinite(ex.first_collision_s) and ex.first_collision_s < 300 * dynamics.DT


def test_perturbations_are_seeded_and_within_their_range():
    a, b = CarPerturbation().sample(3), CarPerturbation().sample(3)
    assert a.factors == b.factors
    assert a.factors != CarPerturbation().sample(4).factors
    assert all(0.8 <= f <= 1.2 for f in a.factors.values())
    assert a.delay_steps == 2  # 0.04 s
    assert CarPerturbation().scaled(0.0).sample(3).params is None  # the nominal, compiled model


def test_unknown_keys_and_unreachable_controllers_are_named():
    with pytest.raises(ValueError, match="masss"):
        CarPerturbation.from_options({"masss": 0.1})
    with pytest.raises(ValueError, match="mass must be < 1"):
        CarPerturbation.from_options({"mass": 1.5})
    with pytest.raises(TrackError, match="mpc"):
        resolve_controllers("ant", ["mpc"], False)
    with pytest.raises(ValueError, match="pid"):
        make_controller("pid")
    assert resolve_controllers("car", ["open-loop", "tracker"], True) == ["open-loop", "mpc", "replan"]


def test_deviation_is_the_distance_to_the_polyline():
    line = np.array([[0.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(path_deviation(line, np.array([[0.5, 0.1], [2.0, 0.0]])), [0.1, 1.0],
                               atol=3e-3)


class Weave:
    """A planner that returns :func:`weave` (deterministic, no search)."""

    name = "track-weave"

    def plan(self, problem, budget_s, seed):
        states, actions = weave(problem)
        return PlanResult.solved(problem, states, actions, 0.01)


register_planner("track-weave", Weave)


class Drift(Weave):
    """Like :class:`Weave`, but with a throttle ramp ``$TRACK_DRIFT`` steps longer, as an anytime
    planner's result depends on how far its budget took it: a re-plan in another process at
    another time need not find the run's path."""

    name = "track-drift"

    def plan(self, problem, budget_s, seed):
        states, actions = weave(problem, ramp_steps=10 + int(os.environ.get("TRACK_DRIFT", "0")))
        return PlanResult.solved(problem, states, actions, 0.01)


register_planner("track-drift", Drift)


@pytest.fixture()
def solved_folder(tmp_path, scenario_file):
    """A results folder with one solved trial of the weave planner on the Open scenario."""
    out = tmp_path / "res"
    assert main(["run", "--planners", "track-weave", "--plugin", PLUGIN, "--scenario-file",
                 str(scenario_file), "--trials", "1",
                 "--time-limit", "5", "--workers", "1", "--out", str(out), "--no-progress",
                 "--no-report"]) == 0
    return out


def test_track_writes_rows_and_resumes(solved_folder):
    cfg = TrackConfig(solved_folder, controllers=["open-loop", "tracker"], levels=[0.0, 1.0],
                      video=True, video_limit=1)
    counts = run_tracking(cfg, echo=False)
    assert counts["runs"] == 4 and counts["not_reproduced"] == 0
    df = load_tracking(solved_folder)
    assert len(df) == 4 and df["reproduced"].all()
    for video in df["video"]:  # one per controller x level; GIF without an encoder, and a poster
        assert (solved_folder / video).stat().st_size > 0
        assert (solved_folder / video).with_suffix(".png").is_file()
    nominal = df[df["level"] == 0.0]
    assert nominal["reached"].all() and (nominal["max_deviation_m"] < 1e-9).all()
    perturbed = df[(df["level"] == 1.0)].set_index("controller")
    assert perturbed.loc["mpc", "reached"]
    # a rerun skips every row; a torn tail is cut off and only that run is redone
    assert run_tracking(cfg, echo=False)["runs"] == 0
    path = solved_folder / TRACK_FILE
    path.write_bytes(path.read_bytes() + b"car,track-weave,Open,0,mpc,2")
    with pytest.warns(UserWarning):
        assert run_tracking(cfg, echo=False)["runs"] == 0
    assert len(load_tracking(solved_folder)) == 4


def test_run_keeps_each_solved_paths_actions_and_track_executes_them(solved_folder):
    from benchmarks.store import path_file, read_actions

    kept = read_actions(solved_folder, "track-weave", "Open", 0)
    assert kept is not None and (solved_folder / path_file("track-weave", "Open", 0)).is_file()
    np.testing.assert_array_equal(kept, weave(open_problem())[1])   # the validated actions, exact
    counts = run_tracking(TrackConfig(solved_folder, controllers=["open-loop"], levels=[0.0]), echo=False)
    assert counts["recorded"] == 1 and counts["re-planned"] == 0 and counts["not_reproduced"] == 0
    row = load_tracking(solved_folder).iloc[0]
    assert row["path_source"] == "recorded" and row["reproduced"] and row["max_deviation_m"] < 1e-9
    from benchmarks.tracking import tracking_sections

    assert "the path that run recorded (paths/)" in tracking_sections(solved_folder)[0].text


def test_a_path_a_replan_cannot_find_again_is_tracked_from_its_recorded_actions(tmp_path, scenario_file,
                                                                                monkeypatch):
    out = tmp_path / "drift"
    assert main(["run", "--planners", "track-drift", "--plugin", PLUGIN, "--scenario-file",
                 str(scenario_file), "--trials", "1", "--time-limit", "5", "--workers", "1",
                 "--out", str(out), "--no-progress", "--no-report"]) == 0
    cfg = TrackConfig(out, controllers=["open-loop"], levels=[0.0])
    counts = run_tracking(cfg, echo=False)
    assert counts["runs"] == 1 and counts["recorded"] == 1 and counts["not_reproduced"] == 0
    assert load_tracking(out).iloc[0]["reached"]
    # the same folder without its paths (as one written before they were kept): the re-plan differs
    shutil.rmtree(out / "paths")
    (out / TRACK_FILE).unlink()
    monkeypatch.setenv("TRACK_DRIFT", "1")
    counts = run_tracking(cfg, echo=False)
    assert counts["re-planned"] == 1 and counts["not_reproduced"] == 1 and counts["runs"] == 0
    row = load_tracking(out).iloc[0]
    assert not row["reproduced"] and row["path_source"] == "re-planned"
    assert "the re-plan did not reproduce the recorded path" in row["error"]


def test_a_damaged_or_foreign_recorded_path_is_named_and_not_executed(solved_folder):
    from benchmarks.store import path_file

    target = solved_folder / path_file("track-weave", "Open", 0)
    cfg = TrackConfig(solved_folder, controllers=["open-loop"], levels=[0.0])
    np.save(target, weave(open_problem())[1][:-5])                 # another path: 5 steps short
    assert run_tracking(cfg, echo=False)["not_reproduced"] == 1
    row = load_tracking(solved_folder).iloc[0]
    assert not row["reproduced"] and "track-weave/Open_000.npy" in row["error"]
    assert "did not reproduce" in row["error"] or "is invalid" in row["error"]
    (solved_folder / TRACK_FILE).unlink()
    target.write_bytes(b"not an array")
    assert run_tracking(cfg, echo=False)["not_reproduced"] == 1
    assert "not a readable .npy file" in load_tracking(solved_folder).iloc[0]["error"]


def test_a_folder_without_solved_trials_or_of_another_robot_is_refused(tmp_path, capsys):
    empty = tmp_path / "none"
    with ResultStore(empty) as store:
        store.append({"robot": "car", "planner": "rrt", "scenario": "Race", "trial": 0,
                      "status": "failed", "success": False})
    assert _track_exit(["track", str(empty)]) == 2
    assert "no solved trials" in capsys.readouterr().err
    other = tmp_path / "point"
    with ResultStore(other) as store:
        store.append({"robot": "point", "planner": "rrt", "scenario": "Race", "trial": 0,
                      "status": "solved", "success": True})
    assert _track_exit(["track", str(other)]) == 2
    assert "'point'" in capsys.readouterr().err


def test_bad_track_options_are_named(solved_folder, capsys):
    assert _track_exit(["track", str(solved_folder), "--perturb", "weight=0.1"]) == 2
    assert "weight" in capsys.readouterr().err
    assert _track_exit(["track", str(solved_folder), "--controllers", "mpcc"]) == 2
    assert "mpcc" in capsys.readouterr().err
    assert _track_exit(["track", str(solved_folder), "--replan", "--replan-param", "bogus=1"]) == 2
    assert "bogus" in capsys.readouterr().err
    for flag in ("--local-goal", "--replan-deviation", "--plan-budget"):
        assert _track_exit(["track", str(solved_folder), "--replan", flag, "-1"]) == 2
        assert flag in capsys.readouterr().err


def test_replanning_settings_reach_the_executor(solved_folder):
    cfg = TrackConfig(solved_folder, controllers=["replan"], levels=[1.0], execute_s=0.5,
                      plan_budget_s=1.0, replan_deviation_m=1.0, replan_params={"label": "x"})
    with pytest.raises(TrackError, match="label"):  # the weave planner takes no parameters
        run_tracking(cfg, echo=False)
    cfg.replan_params = {}
    cfg.retry_params = [{"label": "x"}]
    with pytest.raises(TrackError, match="--replan-retry: label=x"):  # a retry's bad parameter too
        run_tracking(cfg, echo=False)
    cfg.retry_params = None
    assert run_tracking(cfg, echo=False)["runs"] == 1
    row = load_tracking(solved_folder).iloc[0]
    # the tracked car stays within 1 m of its plan: segment after segment of the first plan, no
    # replan (weave could not replan from a moving car anyway)
    assert row["controller"] == "replan" and row["replans"] == 0 and row["planning_s"] == 0
    assert row["reached"] and row["stop"] == "goal"
    assert json.loads(row["settings"]) == {"budget_s": 5.0, "execute_s": 0.5, "plan_budget_s": 1.0,
                                           "replan_deviation_m": 1.0}


def _track_exit(argv) -> int:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    return exc.value.code


def test_track_imports_the_plugins_the_run_recorded(tmp_path, scenario_file, capsys):
    # a planner that only a plugin file registers: track must import the file from run.json
    plugin = tmp_path / "weave_plugin.py"
    plugin.write_text("from planners.base import register_planner\n"
                      "from tests.benchmarks.test_tracking import Weave\n"
                      "register_planner('file-weave', Weave)\n")
    out = tmp_path / "res"
    assert main(["run", "--planners", "file-weave", "--plugin", str(plugin), "--scenario-file",
                 str(scenario_file), "--trials", "1", "--time-limit", "5", "--workers", "1",
                 "--out", str(out), "--no-progress", "--no-report"]) == 0
    import sys

    import planners.base as base

    def forget_plugin():  # as in a fresh `ditree-bench track` process
        base._REGISTRY.pop("file-weave")
        for name in [m for m in sys.modules if m.startswith("ditree_plugin_weave_plugin")]:
            del sys.modules[name]

    forget_plugin()
    shutil.rmtree(out / "paths")   # so that track plans the trial again, with the plugin's planner
    counts = run_tracking(TrackConfig(out, controllers=["open-loop"], levels=[0.0]), echo=False)
    assert counts["runs"] == 1 and counts["not_reproduced"] == 0 and counts["re-planned"] == 1
    plugin.unlink()  # a plugin that no longer imports is named
    forget_plugin()
    (out / TRACK_FILE).unlink()
    with pytest.raises(TrackError, match="weave_plugin.py"):
        run_tracking(TrackConfig(out, controllers=["open-loop"], levels=[0.0]), echo=False)


def test_replan_retry_rungs_parse_and_lay_over_the_replans_parameters(tmp_path, solved_folder):
    from benchmarks.cli import build_parser
    from benchmarks.tracking import config_from_args, retry_settings

    def cfg_of(*flags):
        return config_from_args(build_parser().parse_args(["track", str(solved_folder), *flags]))

    assert cfg_of().retry_params is None  # the robot's default
    assert cfg_of("--replan-retry", "none").retry_params == []
    cfg = cfg_of("--replan-retry", "margin=0.1,batch_size=16", "--replan-retry", "margin=0,shape=[1,2]")
    assert cfg.retry_params == [{"margin": 0.1, "batch_size": 16}, {"margin": 0, "shape": [1, 2]}]
    assert retry_settings("ant", cfg, {"margin": 0.3, "k": 1}) == [
        {"margin": 0.1, "batch_size": 16, "k": 1}, {"margin": 0, "shape": [1, 2], "k": 1}]
    with pytest.raises(TrackError, match="--replan-retry 'margin'"):
        cfg_of("--replan-retry", "margin")


def test_replan_settings_are_the_robots_unless_told_otherwise(tmp_path):
    from benchmarks.tracking import REPLAN_DEFAULTS, replan_settings

    kw, params = replan_settings("ant", TrackConfig(tmp_path), {"margin": 0.0, "batch_size": 8})
    ant = REPLAN_DEFAULTS["ant"]
    assert kw["execute_s"] == ant["execute_s"] and kw["local_goal_m"] == ant["local_goal_m"]
    assert params == {"margin": ant["replan_params"]["margin"], "batch_size": 8}
    cfg = TrackConfig(tmp_path, execute_s=1.0, local_goal_m=0.0, replan_params={"margin": 0.1})
    kw, params = replan_settings("ant", cfg, {"margin": 0.0})
    assert kw["execute_s"] == 1.0 and kw["local_goal_m"] is None and params["margin"] == 0.1  # 0: off
    kw, params = replan_settings("car", TrackConfig(tmp_path), {"margin": 0.06})
    assert kw == {"execute_s": 2.0, "replan_deviation_m": None, "local_goal_m": None, "plan_budget_s": None,
                  "retry_budget_s": None, "keep_s": None,
                  "keep_tolerance_m": None}
    assert params == {"margin": 0.06}
