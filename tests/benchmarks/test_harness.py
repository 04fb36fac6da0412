"""The harness: validation, isolation (crash, hang, tamper), resume after kill -9, bad arguments, Ray.

This module doubles as a planner plugin: the trial processes import it by file path
(``--plugin <this file>``), which registers the toy planners below.
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.runner import (
    BenchConfig,
    TrialSpec,
    finish_trial,
    make_problem,
    run_benchmark,
    trial_seed,
)
from benchmarks.store import COLUMNS, read_results
from benchmarks.trial_process import _result_payload
from benchmarks.validate import validate_solution
from ditree_envs.scenarios import get_scenario, read_scenario_file
from planners.base import PlanResult, register_planner

PLUGIN = str(Path(__file__).resolve())


# --- toy planners (registered when this file is imported, also inside trial processes) --------
def straight_solution(problem) -> tuple[np.ndarray, np.ndarray]:
    """Full throttle, wheels straight, until the goal: a known-good path on the open map."""
    states, actions = [problem.start], []
    while not problem.goal_reached(states[-1][None])[0]:
        a = np.array([10.0, 0.0])
        states.append(problem.propagate(states[-1][None], a[None, None])[0, 1])
        actions.append(a)
        if len(actions) > 2000:
            raise RuntimeError("the straight path never reached the goal")
    return np.array(states), np.array(actions)


def tamper(actions: np.ndarray) -> np.ndarray:
    bad = actions.copy()
    bad[10:90, 1] = 2.0  # steer hard left: into the wall
    return bad


class _Toy:
    name = "toy"
    implementation = "toy"

    def plan(self, problem, budget_s, seed):
        t0 = time.perf_counter()
        states, actions = self.solve(problem, budget_s)
        return PlanResult(True, states, actions, time.perf_counter() - t0, iterations=len(actions),
                          tree_size=len(states), implementation=f"toy-{self.name}",
                          tree=np.stack([states[:-1, :2], states[1:, :2]], axis=1))

    def solve(self, problem, budget_s):
        return straight_solution(problem)


class Straight(_Toy):
    name = "straight"


class Tampered(_Toy):
    """Claims the straight path's states but returns altered actions."""

    name = "tamper"

    def solve(self, problem, budget_s):
        states, actions = straight_solution(problem)
        return states, tamper(actions)


class Sleepy(_Toy):
    name = "sleepy"

    def solve(self, problem, budget_s):
        time.sleep(0.3)
        return straight_solution(problem)


class Hang:
    name = "hang"

    def plan(self, problem, budget_s, seed):
        while True:  # ignores its budget: must be hard-killed
            pass


class Raise:
    name = "raise"

    def plan(self, problem, budget_s, seed):
        raise RuntimeError("boom from the planner")


def _needs_missing_dependency():
    import not_a_real_module_for_ditree  # noqa: F401


for _name, _factory in {"toy-straight": Straight, "toy-tamper": Tampered, "toy-sleepy": Sleepy,
                        "toy-hang": Hang, "toy-raise": Raise,
                        "toy-needs-dep": _needs_missing_dependency}.items():
    register_planner(_name, _factory)


# --- fixtures ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def problem(scenario_file):
    return make_problem("car", read_scenario_file(scenario_file)[0], seed=0)


def _rows_by_planner(out: Path) -> dict[str, list[dict]]:
    rows: dict[str, list[dict]] = {}
    for r in read_results(out):
        rows.setdefault(r["planner"], []).append(r)
    return rows


# --- the validator ----------------------------------------------------------------------------
def test_validator_accepts_the_known_good_path(problem):
    states, actions = straight_solution(problem)
    v = validate_solution(problem, actions, states)
    assert v.valid, v.message
    assert v.steps == len(actions)
    assert v.path_duration_s == pytest.approx(len(actions) * problem.dt)
    assert v.path_length_m == pytest.approx(np.linalg.norm(states[-1, :2] - states[0, :2]), rel=1e-6)
    assert 0.0 < v.min_clearance_m < 1.5
    assert v.smoothness == 0.0
    # actions past the goal are not executed (the episode ends there), and are reported
    more = np.vstack([actions, np.tile([0.0, 2.0], (50, 1))])
    v2 = validate_solution(problem, more)
    assert v2.valid and "ignored" in v2.message and v2.steps == len(actions)


def test_validator_rejects_the_tampered_toy_solution(problem):
    """The toy-tamper planner's path (each validator check on its own: test_validate.py)."""
    states, actions = straight_solution(problem)
    bad = validate_solution(problem, tamper(actions), states)
    assert not bad.valid
    assert bad.message.startswith("the path does not reach the goal"), bad.message


# --- the status of a trial ----------------------------------------------------------------------
def _outcome(problem, actions: np.ndarray, tts: float, plan_wall_s: float = 0.5) -> dict:
    """A trial process's outcome message for a planner that returned ``actions``."""
    states = problem.propagate(problem.start[None], actions[None])[0]
    result = PlanResult(True, states, actions, time_to_solution_s=tts, iterations=1, tree_size=1,
                        implementation="hand-built")
    return {"kind": "result", "result": _result_payload(result, keep_tree=False),
            "plan_wall_s": plan_wall_s, "setup_s": 0.1, "trial_wall_s": plan_wall_s + 0.1}


def test_a_solution_found_after_the_budget_is_late(problem, scenario_file):
    spec = TrialSpec("car", "toy-straight", read_scenario_file(scenario_file)[0], 0, 0, budget_s=1.0,
                     grace_s=1.0)
    _, actions = straight_solution(problem)
    row, _ = finish_trial(spec, _outcome(problem, actions, tts=0.5))
    assert (row["status"], row["success"], row["valid"]) == ("solved", True, True)
    row, _ = finish_trial(spec, _outcome(problem, actions, tts=1.5))
    assert (row["status"], row["success"], row["valid"]) == ("late", False, True)
    assert row["error"] == "solution found at 1.500 s, after the 1 s budget"
    assert row["time_to_solution_s"] == 1.5 and row["path_length_m"] > 7  # measured all the same
    # a planner that does not time itself is timed by its plan() call
    row, _ = finish_trial(spec, _outcome(problem, actions, tts=float("nan"), plan_wall_s=1.2))
    assert (row["status"], row["time_to_solution_s"]) == ("late", 1.2)
    row, _ = finish_trial(spec, _outcome(problem, tamper(actions), tts=1.5))
    assert (row["status"], row["success"], row["valid"]) == ("invalid", False, False)


def test_seeds_are_stable_and_shared_across_planners():
    assert trial_seed("Race", 3) == trial_seed("Race", 3)
    assert len({trial_seed("Race", t) for t in range(20)}) == 20
    assert trial_seed("Race", 0) != trial_seed("XL3", 0)
    a = make_problem("car", get_scenario("Warehouse1"), seed=trial_seed("Warehouse1", 0))
    b = make_problem("car", get_scenario("Warehouse1"), seed=trial_seed("Warehouse1", 0))
    assert np.array_equal(a.start, b.start) and np.array_equal(a.goal, b.goal)
    assert a.name == "Warehouse1"


# --- a run with good, lying, hanging, crashing and unavailable planners -----------------------
@pytest.fixture(scope="module")
def mixed_run(tmp_path_factory, scenario_file):
    out = tmp_path_factory.mktemp("mixed") / "out"
    argv = ["--planners", "toy-straight,toy-tamper,toy-hang,toy-raise,toy-needs-dep", "--plugin", PLUGIN,
            "--scenario-file", str(scenario_file), "--trials", "1", "--time-limit", "1", "--grace", "1",
            "--workers", "2", "--out", str(out), "--no-progress", "--plots"]
    t0 = time.monotonic()
    code = main(argv)
    return out, code, time.monotonic() - t0


def test_one_crash_or_hang_costs_one_trial(mixed_run):
    out, code, wall = mixed_run
    assert code == 0
    rows = _rows_by_planner(out)
    assert set(rows) == {"toy-straight", "toy-tamper", "toy-hang", "toy-raise"}  # needs-dep skipped
    good, = rows["toy-straight"]
    assert (good["status"], good["success"], good["valid"]) == ("solved", True, True)
    assert good["path_length_m"] > 7 and good["min_clearance_m"] > 0 and good["smoothness"] == 0
    assert good["time_to_solution_s"] <= 1.0 and good["implementation"] == "toy-straight"
    lie, = rows["toy-tamper"]
    assert (lie["status"], lie["success"], lie["valid"]) == ("invalid", False, False)
    assert lie["validation"].startswith("the path does not reach the goal")
    hang, = rows["toy-hang"]
    assert (hang["status"], hang["success"], hang["valid"]) == ("timeout", False, None)
    assert "hard-killed" in hang["error"]
    assert hang["trial_wall_s"] < 1.0 + 1.0 + hang["setup_s"] + 3.0  # killed at budget + grace
    boom, = rows["toy-raise"]
    assert boom["status"] == "crash" and "boom from the planner" in boom["error"]
    assert (out / "logs" / "toy-raise" / "Open_000.traceback.txt").is_file()
    assert (out / "plots" / "toy-straight" / "Open_000.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "report.md").is_file() and (out / "report.html").is_file()
    side = (out / "run.json").read_text()
    assert "git_commit" in side and "numpy" in side and "command_line" in side
    with open(out / "results.csv", newline="") as fh:
        assert next(csv.reader(fh)) == COLUMNS


def test_invalid_and_skipped_planners_are_reported_loudly(tmp_path, scenario_file, capsys):
    out = tmp_path / "out"
    code = main(["--planners", "toy-tamper,toy-needs-dep", "--plugin", PLUGIN, "--scenario-file",
                 str(scenario_file), "--trials", "1", "--time-limit", "1", "--out", str(out),
                 "--no-progress"])
    assert code == 0
    err = capsys.readouterr().err
    assert "INVALID SOLUTION" in err and "toy-tamper" in err
    assert "skipping planner 'toy-needs-dep'" in err and "not_a_real_module_for_ditree" in err
    assert "INVALID SOLUTIONS" in (out / "report.md").read_text()


# --- resume -----------------------------------------------------------------------------------
def _processes_using(folder: Path) -> list[int]:
    """Pids of the processes with a file under ``folder`` open (Linux /proc)."""
    pids = []
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        try:
            if any(os.readlink(fd).startswith(str(folder)) for fd in fd_dir.iterdir()):
                pids.append(int(fd_dir.parent.name))
        except OSError:
            continue
    return pids


def _data_rows(path: Path) -> int:
    return max(0, path.read_text().count("\n") - 1) if path.exists() else 0


def test_resume_after_kill9_neither_loses_nor_duplicates(tmp_path, scenario_file):
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "benchmarks.cli", "run", "--planners", "toy-sleepy", "--plugin", PLUGIN,
            "--scenario-file", str(scenario_file), "--trials", "5", "--time-limit", "5", "--workers", "1",
            "--out", str(out), "--no-progress", "--no-report"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = out / "results.csv"
    deadline = time.monotonic() + 60
    while _data_rows(results) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = results.read_text().splitlines()[1:]
    assert 2 <= len(before) < 5
    with open(results, "a") as fh:  # and a torn last line, as if killed in the middle of a write
        fh.write("car,toy-sleepy,Open,4,123,solv")
    assert main(argv[3:]) == 0
    after = read_results(out)
    keys = [(r["planner"], r["scenario"], r["trial"]) for r in after]
    assert sorted(keys) == [("toy-sleepy", "Open", t) for t in range(5)]
    assert len(set(keys)) == len(keys) == _data_rows(results)
    assert all(r["status"] == "solved" for r in after)
    assert results.read_text().splitlines()[1: len(before) + 1] == before  # kept as they were
    assert "trials_already_done" in (out / "run.json").read_text()


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs Linux /proc")
def test_killing_the_harness_kills_its_trials(tmp_path, scenario_file):
    tmp = tmp_path / "tmp"  # trial processes keep their log files here: that finds them in /proc
    tmp.mkdir()
    argv = [sys.executable, "-m", "benchmarks.cli", "run", "--planners", "toy-hang", "--plugin", PLUGIN,
            "--scenario-file", str(scenario_file), "--trials", "1", "--time-limit", "60",
            "--out", str(tmp_path / "out"), "--no-progress", "--no-report"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "TMPDIR": str(tmp)})
    run_json = tmp_path / "out" / "run.json"  # written once the probes are done

    def trials() -> list[int]:
        return [pid for pid in _processes_using(tmp) if pid != proc.pid] if run_json.exists() else []

    deadline = time.monotonic() + 60
    while not trials() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # past its set-up: planning (a trial in set-up would die at its next send)
    try:
        assert trials(), "no trial process started"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 10
    while _processes_using(tmp) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _processes_using(tmp), "a trial process outlived the harness"


# --- bad arguments ----------------------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (["--planners", "no-such-planner"], "unknown planner(s) no-such-planner"),
    (["--scenarios", "Atlantis"], "unknown scenario 'Atlantis'"),
    (["--time-limit", "0"], "--time-limit must be > 0"),
    (["--time-limit", "-3"], "--time-limit must be > 0"),
    (["--trials", "0"], "--trials must be at least 1"),
    (["--workers", "0"], "--workers must be at least 1"),
    (["--robot", "boat"], "unknown robot 'boat'"),
    (["--scenario-file", "/no/such/file.csv"], "scenario file not found"),
    (["--planners", "toy-straight", "--param", "goal_bias=0.1"], "expected PLANNER.KEY=VALUE"),
    (["--planners", "toy-straight", "--param", "rrt.goal_bias=0.1"], "is not in this run"),
    (["--plugin", "no_such_plugin_module_xyz"], "cannot import"),
])
def test_bad_arguments_give_clear_errors(args, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--plugin", PLUGIN, "--out", str(tmp_path / "o"), *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not (tmp_path / "o" / "results.csv").exists()


def test_a_scenario_that_cannot_be_built_stops_the_run(tmp_path, scenario_file, capsys):
    bad = scenario_file.parent / "walled.csv"
    bad.write_text("scenario_name,maze_name,start_row,start_col,start_deg,goal_row,goal_col\n"
                   "Walled,open,0,0,0,2,9\n")
    with pytest.raises(SystemExit) as exc:
        main(["--plugin", PLUGIN, "--planners", "toy-straight", "--scenario-file", str(bad),
              "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert "scenario 'Walled'" in capsys.readouterr().err


def test_report_and_export_need_a_results_folder(tmp_path, capsys):
    for argv in (["report", str(tmp_path)], ["export", str(tmp_path), "--ompl-log", str(tmp_path / "x.log")]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
    assert "no results.csv" in capsys.readouterr().err


# --- Ray --------------------------------------------------------------------------------------
def test_ray_backend_on_a_local_ray(tmp_path, scenario_file):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, _node_ip_address="127.0.0.1",
             object_store_memory=100 * 2**20, logging_level="ERROR")
    try:
        cfg = BenchConfig(robot="car", planners=["toy-straight", "toy-raise"],
                          scenarios=read_scenario_file(scenario_file), trials=1, time_limit_s=2.0,
                          out_dir=tmp_path / "out", workers=1, backend="ray", plugins=(PLUGIN,))
        counts = run_benchmark(cfg, progress=False)
    finally:
        ray.shutdown()
    assert counts == {"solved": 1, "crash": 1}
    rows = _rows_by_planner(tmp_path / "out")
    assert all(r["valid"] is True for r in rows["toy-straight"])
    assert all("boom" in r["error"] for r in rows["toy-raise"])
    assert [r["seed"] for r in rows["toy-straight"]] == [trial_seed("Open", 0)]
    assert rows["toy-straight"][0]["host"]  # the node that ran it
