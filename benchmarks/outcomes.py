"""Turning a trial's outcome into its results row: validation, metrics and plots, in the supervisor."""

from __future__ import annotations

import json
import math
import signal
import traceback
from typing import Any

from ditree_envs.problem import PlanningProblem

from .cost_history import check_history, encode_history
from .store import artefact_stem, encode_actions, now_iso, path_file
from .trials import TrialSpec, make_problem

TIME_SPLIT_COLUMNS = ("time_sampling_s", "time_propagation_s", "time_collision_s", "time_nearest_neighbour_s")


def _signal_name(code: int | None) -> str:
    if code is None or code >= 0:
        return f"exit code {code}"
    try:
        return f"signal {signal.Signals(-code).name}"
    except ValueError:
        return f"signal {-code}"


def _artefact_stem(spec: TrialSpec) -> str:
    return artefact_stem(spec.planner, spec.scenario.name if spec.scenario else "-", spec.trial)


_PROBLEMS: dict[tuple, PlanningProblem] = {}


def _problem_for(spec: TrialSpec) -> PlanningProblem:
    key = (spec.robot, spec.scenario, spec.seed)
    if key not in _PROBLEMS:
        if len(_PROBLEMS) > 64:
            _PROBLEMS.clear()
        _PROBLEMS[key] = make_problem(spec.robot, spec.scenario, spec.seed)
    return _PROBLEMS[key]


def _plot_into(files: dict[str, bytes], stem: str, spec: TrialSpec, path, tree, row: dict) -> None:
    """Add the trial's PNG to ``files``; a plotting error is logged, never fatal."""
    from .plots import trial_png
    try:
        files[f"plots/{stem}.png"] = trial_png(_problem_for(spec), path, tree, row)
    except Exception:  # noqa: BLE001
        files[f"logs/{stem}.plot-error.txt"] = traceback.format_exc().encode()


def finish_trial(spec: TrialSpec, outcome: dict) -> tuple[dict[str, Any], dict[str, bytes]]:
    """Validate a trial's outcome and build its results row; returns (row, artefact files).

    Runs in the supervisor: the problem is rebuilt here from the scenario and seed, so nothing
    the planner did to its own copy can influence the verdict.
    """
    from .validate import validate_solution

    row: dict[str, Any] = {
        "robot": spec.robot, "planner": spec.planner, "scenario": spec.scenario.name, "trial": spec.trial,
        "seed": spec.seed, "success": False, "valid": None, "time_limit_s": spec.budget_s,
        "trial_wall_s": outcome.get("trial_wall_s"), "setup_s": outcome.get("setup_s"),
        "prepare_s": outcome.get("prepare_s"), "cold_setup_s": outcome.get("cold_setup_s"),
        "params": json.dumps(spec.params, sort_keys=True), "host": outcome.get("host"),
        "iterations": None, "tree_size": None, "finished_at": now_iso(),
    }
    files: dict[str, bytes] = {}
    stem = _artefact_stem(spec)
    kind = outcome.get("kind")
    validation = None
    if kind == "timeout":
        row["status"] = "timeout"
        if outcome.get("phase") == "setup":
            row["status"] = "crash"
            row["error"] = (f"setup (building the problem and planner) did not finish in "
                            f"{spec.setup_timeout_s:g} s")
        else:
            row["error"] = (f"timeout: hard-killed {spec.budget_s:g} s + {spec.grace_s:g} s grace after "
                            f"planning began")
    elif kind == "died":
        row["status"] = "crash"
        row["error"] = (f"the trial process died during {outcome.get('phase')} "
                        f"({_signal_name(outcome.get('exitcode'))})")
    elif kind == "error":
        row["status"] = "crash"
        row["error"] = f"{outcome.get('stage')}: {outcome.get('error')}"
        files[f"logs/{stem}.traceback.txt"] = outcome.get("traceback", "").encode()
    elif kind == "result":
        res = outcome["result"]
        row.update(iterations=res["iterations"], tree_size=res["tree_size"],
                   implementation=res["implementation"], plan_wall_s=outcome.get("plan_wall_s"),
                   peak_rss_mb=outcome.get("peak_rss_mb"),
                   extra=json.dumps(res["extra"], sort_keys=True)[:4000] if res["extra"] else "")
        params = res["params"] or outcome.get("params") or spec.params
        row["params"] = json.dumps(params, sort_keys=True, default=str)
        load = res["extra"].get("policy_load_s") if isinstance(res["extra"], dict) else None
        row["policy_load_s"] = load if isinstance(load, (int, float)) else None
        for phase, secs in res["time_split"].items():
            col = f"time_{phase}_s"
            if col in TIME_SPLIT_COLUMNS:
                row[col] = secs
        tts = res["time_to_solution_s"]
        if res["success"] and not math.isfinite(tts):
            tts = outcome.get("plan_wall_s", float("nan"))  # the planner did not time itself
        if res["success"]:
            row["time_to_solution_s"] = tts
            cold = outcome.get("cold_setup_s")
            row["cold_time_to_solution_s"] = cold + tts if cold is not None and math.isfinite(tts) else None
            validation = validate_solution(_problem_for(spec), res["actions"], res["states"])
            row["valid"] = validation.valid
            row["validation"] = validation.message
            row["goal_distance_m"] = validation.goal_distance_m
            if not validation.valid:
                row["status"] = "invalid"
            else:
                row.update(path_length_m=validation.path_length_m, path_duration_s=validation.path_duration_s,
                           min_clearance_m=validation.min_clearance_m, smoothness=validation.smoothness,
                           path_steps=validation.steps)
                files[path_file(spec.planner, spec.scenario.name, spec.trial)] = encode_actions(
                    validation.actions)
                if tts <= spec.budget_s:
                    row["status"], row["success"] = "solved", True
                else:
                    row["status"] = "late"
                    row["error"] = f"solution found at {tts:.3f} s, after the {spec.budget_s:g} s budget"
        else:
            row["status"] = "failed"
        history, metric, note = check_history(res.get("cost_history", []), res.get("cost_metric", ""),
                                              spec.budget_s + spec.grace_s, bool(res["success"]))
        row["cost_history"], row["cost_metric"] = encode_history(history), metric
        if note:
            row["validation"] = f"{row['validation']}; {note}" if row.get("validation") else note
        if spec.plot:
            path = validation.states if validation is not None else None
            _plot_into(files, stem, spec, path, res.get("tree"), row)
    else:
        row["status"] = "crash"
        row["error"] = f"unexpected outcome {kind!r}"
    if spec.plot and f"plots/{stem}.png" not in files:
        _plot_into(files, stem, spec, None, None, row)
    if outcome.get("log", "").strip():
        files[f"logs/{stem}.log"] = outcome["log"].encode()
    return row, files


def finish_trial_safely(spec: TrialSpec, outcome: dict) -> tuple[dict[str, Any], dict[str, bytes]]:
    """:func:`finish_trial`, but a failure of the harness itself costs this trial only."""
    try:
        return finish_trial(spec, outcome)
    except Exception as exc:  # noqa: BLE001
        row = crash_row(spec, f"harness: could not finish the trial: {type(exc).__name__}: {exc}")
        row.update(trial_wall_s=outcome.get("trial_wall_s"), setup_s=outcome.get("setup_s"),
                   host=outcome.get("host"))
        return row, {f"logs/{_artefact_stem(spec)}.harness.txt": traceback.format_exc().encode()}

def crash_row(spec: TrialSpec, error: str) -> dict[str, Any]:
    """The row of a trial whose supervisor itself failed (e.g. a lost Ray node)."""
    return {"robot": spec.robot, "planner": spec.planner, "scenario": spec.scenario.name,
            "trial": spec.trial, "seed": spec.seed, "status": "crash", "success": False, "valid": None,
            "time_limit_s": spec.budget_s, "params": json.dumps(spec.params, sort_keys=True),
            "error": error, "finished_at": now_iso()}

