"""The trial process: the child side of an isolated trial.

:func:`_child_main` is the target of the ``spawn`` process (so it must stay importable at module
level): it builds the problem and the planner, plans, and sends the outcome down a pipe.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import sys
import time
import traceback
from typing import Any

import numpy as np

from .cost_history import history_payload
from .trials import TrialSpec, env_class, load_plugins, make_problem


def _jsonable(obj: Any, depth: int = 0) -> Any:
    """A JSON-safe copy of planner params/extras (small arrays as lists, big ones summarised)."""
    if depth > 6:
        return repr(obj)
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else str(obj)
    if isinstance(obj, np.generic):
        return _jsonable(obj.item(), depth + 1)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist(), depth + 1) if obj.size <= 16 else f"array{tuple(obj.shape)}"
    if isinstance(obj, dict):
        return {str(k): _jsonable(v, depth + 1) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v, depth + 1) for v in obj[:64]]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(dataclasses.asdict(obj), depth + 1)
    return repr(obj)


def planner_params(planner: Any, given: dict) -> dict:
    """The tunables a planner object runs with, as far as it exposes them."""
    for attr in ("cfg", "config", "params"):
        value = getattr(planner, attr, None)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return _jsonable(dataclasses.asdict(value))
        if isinstance(value, dict):
            return _jsonable(value)
    return _jsonable(given)


def _result_payload(result: Any, keep_tree: bool) -> dict:
    for attr in ("success", "states", "actions"):
        if not hasattr(result, attr):
            raise TypeError(f"plan() returned {type(result).__name__}, not a PlanResult")
    tree = getattr(result, "tree", None)
    return {
        "success": bool(result.success),
        "states": np.asarray(result.states, dtype=np.float64),
        "actions": np.asarray(result.actions, dtype=np.float64),
        "time_to_solution_s": float(getattr(result, "time_to_solution_s", float("nan"))),
        "iterations": int(getattr(result, "iterations", 0) or 0),
        "tree_size": int(getattr(result, "tree_size", 0) or 0),
        "time_split": {str(k): float(v) for k, v in (getattr(result, "time_split", None) or {}).items()},
        "params": _jsonable(getattr(result, "params", None) or {}),
        "implementation": str(getattr(result, "implementation", "") or ""),
        "tree": np.asarray(tree, dtype=np.float32) if keep_tree and tree is not None else None,
        "extra": _jsonable(getattr(result, "extra", None) or {}),
        "cost_history": history_payload(getattr(result, "cost_history", None)),
        "cost_metric": str(getattr(result, "cost_metric", "") or ""),
    }


def _die_with_parent() -> None:
    """Linux: have the kernel kill this process if its parent goes (no orphaned trials)."""
    try:
        import ctypes
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _peak_rss_mb() -> float:
    try:
        import resource
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    except (ImportError, OSError):
        return float("nan")


def _watch_lifeline(lifeline) -> None:
    """Kill this process as soon as the supervisor is gone (its end of the pipe closes)."""
    def watch() -> None:
        try:
            lifeline.recv()
        except (EOFError, OSError):
            pass
        os.kill(os.getpid(), signal.SIGKILL)

    import threading
    threading.Thread(target=watch, name="ditree-lifeline", daemon=True).start()


def _child_main(conn, lifeline, spec: TrialSpec, log_path: str | None, mode: str) -> None:
    """Body of a trial process: build the problem and the planner, plan, send the result.

    The process kills itself when the supervisor dies (``lifeline``). SIGALRM's default action
    (terminate) backs up the supervisor's kill: it fires even while a planner holds the GIL in
    native code.
    """
    t0 = time.perf_counter()
    marks = {"entered": time.monotonic()}  # CLOCK_MONOTONIC, as the supervisor's launch time
    _watch_lifeline(lifeline)
    _die_with_parent()
    if log_path:
        fd = os.open(log_path, os.O_WRONLY | os.O_APPEND)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.alarm(int(math.ceil(spec.setup_timeout_s + 10)))
    stage = "setup"
    try:
        load_plugins(spec.plugins)
        from planners.base import check_planner, make_planner, prepare_planner
        marks["imported"] = time.monotonic()
        if mode == "probe":
            planner = make_planner(spec.planner, **spec.params)
            if spec.robot:
                check_planner(planner, spec.robot)
            conn.send({"kind": "probe", "params": planner_params(planner, spec.params),
                       "module": type(planner).__module__})
            return
        env_class(spec.robot)  # imported here only to time it apart from building the problem
        marks["env_imported"] = time.monotonic()
        problem = make_problem(spec.robot, spec.scenario, spec.seed)
        marks["problem"] = time.monotonic()
        planner = make_planner(spec.planner, **spec.params)
        marks["planner"] = time.monotonic()
        prepare_s = prepare_planner(planner, problem)
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)
        marks["prepared"] = time.monotonic()
        setup_cpu_s = time.process_time()  # CPU time of this process so far, interpreter start included
        setup_s = time.perf_counter() - t0
        conn.send({"kind": "started", "setup_s": setup_s, "prepare_s": prepare_s})
        stage = "plan"
        signal.alarm(int(math.ceil(spec.budget_s + spec.grace_s + 10)))
        t_plan = time.monotonic()  # CLOCK_MONOTONIC: the supervisor's launch time is on the same clock
        t1 = time.perf_counter()
        result = planner.plan(problem, spec.budget_s, spec.seed)
        plan_wall = time.perf_counter() - t1
        signal.alarm(120)  # time to hand the result over
        stage = "result"
        payload = _result_payload(result, keep_tree=spec.plot)
        conn.send({"kind": "result", "result": payload, "plan_wall_s": plan_wall, "setup_s": setup_s,
                   "prepare_s": prepare_s, "plan_started_monotonic": t_plan, "setup_marks": marks,
                   "setup_cpu_s": setup_cpu_s,
                   "modules": sorted(m for m in sys.modules if "." not in m),
                   "peak_rss_mb": _peak_rss_mb(), "params": planner_params(planner, spec.params)})
    except BaseException as exc:  # noqa: B036  (a planner's SystemExit is a crash too)
        missing = exc.name if isinstance(exc, ImportError) else None
        try:
            conn.send({"kind": "error", "stage": stage, "error": f"{type(exc).__name__}: {exc}",
                       "traceback": traceback.format_exc(), "missing_module": missing})
        except Exception:  # noqa: BLE001  (the pipe is gone; the exit code tells the rest)
            pass
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
            conn.close()
        finally:
            os._exit(0)  # skip interpreter teardown (some native planners crash in it)
