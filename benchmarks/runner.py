"""Trials: what one is, where its problem and seed come from, and how it is run.

Each trial runs in a fresh Python process of its own (started with ``spawn``: nothing is
inherited, so every import and load a planner needs is paid inside the trial and counted). The
trial process builds the problem and the planner and calls the planner's optional ``prepare``
(one-off loads such as a policy network) under the set-up allowance (``setup_timeout_s``); only
then does it plan. The supervisor (the harness, or a Ray task) gives the planner ``budget_s`` and
hard-kills the process at ``budget_s + grace_s`` after planning began, so a slow load never costs
a trial its budget, and a crash or a hang costs that trial and nothing else.

Two clocks per trial: ``time_to_solution_s`` is the planner's own, planning after set-up;
``cold_time_to_solution_s`` is measured by the supervisor from the moment it launches the trial
process (interpreter start, imports, problem, planner, ``prepare``) plus the planning time, the
same way for every planner: what a user waits for who runs one query in a new process.

Validation, quality metrics and plots happen in the supervisor, after the trial process has ended,
outside any timed region and in a process the planner never ran in.

Backends: ``local`` keeps up to ``workers`` trial processes alive at once; ``ray`` sends each trial
to a Ray cluster as a task, and the task runs the very same isolated trial on its node.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import json
import math
import multiprocessing as mp
import os
import re
import signal
import socket
import sys
import tempfile
import time
import traceback
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing import connection as mp_connection
from pathlib import Path
from typing import Any

import numpy as np

from ditree_envs.maze import builtin_map_path
from ditree_envs.problem import PlanningProblem
from ditree_envs.scenarios import Scenario

from .store import ResultStore, machine_info, now_iso

#: Gymnasium env class per robot ("module:Class"); imported only when that robot is used.
ROBOT_ENVS = {
    "car": "ditree_envs.car.env:CarMazeEnv",
    "ant": "ditree_envs.ant.env:AntMazeEnv",
}
#: The pip extra that brings a robot's optional dependencies.
ROBOT_EXTRAS = {"ant": "ant"}
#: How long building the problem and the planner may take before a trial counts as hung [s].
SETUP_TIMEOUT_S = 300.0
#: Thread-count variables set to 1 for trial processes (two threads on two contended cores ran
#: 10x slower here; one trial per core is the unit of parallelism).
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")
LOG_TAIL_BYTES = 20_000
#: The largest budget and grace [s] (about 11.6 days): a trial's backstop is a ``signal.alarm``
#: of budget + grace + 10 whole seconds, which must stay below 2**31.
MAX_SECONDS = 1_000_000
TIME_SPLIT_COLUMNS = ("time_sampling_s", "time_propagation_s", "time_collision_s", "time_nearest_neighbour_s")


# --- problems, seeds, budgets -----------------------------------------------------------------
def env_class(robot: str):
    """The Gymnasium env class of a robot, imported lazily (the ant needs MuJoCo)."""
    if robot not in ROBOT_ENVS:
        raise ValueError(f"unknown robot {robot!r}; choose from {', '.join(ROBOT_ENVS)}")
    module, cls = ROBOT_ENVS[robot].split(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as exc:
        extra = ROBOT_EXTRAS.get(robot)
        hint = f" (pip install 'ditree[{extra}]')" if extra else ""
        raise ImportError(f"the {robot} robot needs {module}, which failed to import: {exc}{hint}") from exc


def make_problem(robot: str, scenario: Scenario, seed: int | None = None) -> PlanningProblem:
    """The planning problem of ``scenario`` for ``robot``, as the robot's env hands it out.

    Built-in scenarios go through the env's ``scenario=`` argument; a user's own scenario (from
    a scenario file) through its map path and cells. The env is reset with ``seed`` so that a
    robot whose reset is random (the ant's start noise) gives every planner the same problem.
    """
    cls = env_class(robot)
    if scenario.split in ("test", "validation") and scenario.map_path is None:
        env = cls(scenario=scenario.name)
    else:
        env = cls(maze_map=scenario.map_path or builtin_map_path(scenario.map_name),
                  start_cell=scenario.start_cell, start_heading_deg=scenario.start_heading_deg,
                  goal_cell=scenario.goal_cell)
    try:
        env.reset(seed=seed)
        problem = env.unwrapped.planning_problem()
    finally:
        env.close()
    problem.name = scenario.name
    return problem


def trial_seed(scenario: str, trial: int) -> int:
    """The seed of a trial: a stable hash of (scenario, trial), the same for every planner."""
    return zlib.crc32(f"{scenario}#{trial}".encode()) & 0x7FFFFFFF


def kill_grace(budget_s: float) -> float:
    """Time past the budget before a trial is hard-killed: max(5 s, 10 % of the budget)."""
    return max(5.0, 0.1 * float(budget_s))


@dataclass(frozen=True)
class TrialSpec:
    """Everything a trial process needs (picklable; sent to the process or the Ray task)."""

    robot: str
    planner: str
    scenario: Scenario | None
    trial: int
    seed: int
    budget_s: float
    grace_s: float
    params: dict = field(default_factory=dict)
    plugins: tuple[str, ...] = ()
    plot: bool = False
    setup_timeout_s: float = SETUP_TIMEOUT_S

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.robot, self.planner, self.scenario.name if self.scenario else "", self.trial)

    @property
    def label(self) -> str:
        return f"{self.planner} on {self.scenario.name if self.scenario else '-'} trial {self.trial}"


def expand_trials(robot: str, planners: list[str], scenarios: list[Scenario], trials: int, budget_s: float,
                  *, params: dict[str, dict] | None = None, plugins: tuple[str, ...] = (),
                  plot: bool = False, grace_s: float | None = None) -> list[TrialSpec]:
    """planners x scenarios x trials, trial index outermost so a cut-short run stays balanced."""
    params = params or {}
    grace = kill_grace(budget_s) if grace_s is None else float(grace_s)
    return [TrialSpec(robot, p, sc, t, trial_seed(sc.name, t), float(budget_s), grace,
                      dict(params.get(p, {})), tuple(plugins), plot)
            for t in range(trials) for sc in scenarios for p in planners]


# --- plugins ----------------------------------------------------------------------------------
def load_plugins(plugins) -> list[str]:
    """Import each plugin: a module path (``mypkg.planners``) or a ``.py`` file path.

    A plugin registers its planners with :func:`planners.register_planner` when imported.
    """
    loaded = []
    for plugin in plugins:
        if plugin.endswith(".py") or os.sep in plugin:
            path = Path(plugin).resolve()
            if not path.is_file():
                raise ImportError(f"plugin file not found: {plugin}")
            name = "ditree_plugin_" + re.sub(r"\W", "_", path.stem) + f"_{zlib.crc32(str(path).encode()):x}"
            if name not in sys.modules:
                spec = importlib.util.spec_from_file_location(name, path)
                module = importlib.util.module_from_spec(spec)
                sys.modules[name] = module
                try:
                    spec.loader.exec_module(module)
                except BaseException:
                    del sys.modules[name]
                    raise
            loaded.append(name)
        else:
            importlib.import_module(plugin)
            loaded.append(plugin)
    return loaded


# --- the trial process ------------------------------------------------------------------------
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
        from planners.base import make_planner, prepare_planner
        if mode == "probe":
            planner = make_planner(spec.planner, **spec.params)
            conn.send({"kind": "probe", "params": planner_params(planner, spec.params),
                       "module": type(planner).__module__})
            return
        problem = make_problem(spec.robot, spec.scenario, spec.seed)
        planner = make_planner(spec.planner, **spec.params)
        prepare_s = prepare_planner(planner, problem)
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)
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
                   "prepare_s": prepare_s, "plan_started_monotonic": t_plan,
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


_CONTEXT = None


def _mp_context():
    """The ``spawn`` context: each trial a fresh interpreter, one thread per numeric library."""
    global _CONTEXT
    if _CONTEXT is None:
        for var in THREAD_VARS:
            os.environ[var] = "1"
        _CONTEXT = mp.get_context("spawn")
    return _CONTEXT


def _log_dir() -> Path:
    """Where trial processes write their output while they run; a supervisor that was killed
    leaves its files here, and the next one removes them (:func:`_clean_stale_logs`)."""
    d = Path(tempfile.gettempdir()) / f"ditree-trial-logs-{os.getuid() if hasattr(os, 'getuid') else 0}"
    d.mkdir(exist_ok=True)
    return d


def _clean_stale_logs() -> int:
    """Remove trial logs of supervisors that are no longer running; returns how many."""
    removed = 0
    for f in _log_dir().glob("trial-*.log"):
        try:
            pid = int(f.name.split("-")[1])
            os.kill(pid, 0)
            continue  # its supervisor is alive
        except (ValueError, IndexError):
            pass
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        try:
            f.unlink()
            removed += 1
        except OSError:
            pass
    return removed


class _TrialProcess:
    """One running trial, seen from the supervisor."""

    def __init__(self, ctx, spec: TrialSpec, mode: str):
        self.spec = spec
        fd, self.log_path = tempfile.mkstemp(prefix=f"trial-{os.getpid()}-", suffix=".log", dir=_log_dir())
        os.close(fd)
        reader, writer = ctx.Pipe(duplex=False)
        life_r, self.lifeline = ctx.Pipe(duplex=False)  # never written: closes when we die
        self.proc = ctx.Process(target=_child_main, args=(writer, life_r, spec, self.log_path, mode),
                                name=f"ditree-trial-{spec.planner}-{spec.trial}")
        self.t_start = time.monotonic()
        self.proc.start()
        writer.close()
        life_r.close()
        self.conn = reader
        self.phase = "setup"
        self.deadline = self.t_start + spec.setup_timeout_s
        self.setup_s = float("nan")
        self.prepare_s = float("nan")
        self.outcome: dict | None = None

    def on_readable(self) -> None:
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            self.proc.join(5)
            self.outcome = {"kind": "died", "exitcode": self.proc.exitcode, "phase": self.phase}
            return
        if msg.get("kind") == "started":
            self.phase = "plan"
            self.setup_s = float(msg["setup_s"])
            self.prepare_s = float(msg.get("prepare_s", float("nan")))
            self.deadline = time.monotonic() + self.spec.budget_s + self.spec.grace_s
            return
        self.outcome = msg
        self.proc.join(10)

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(10)
        if self.outcome is None:
            self.outcome = {"kind": "timeout", "phase": self.phase}

    def close(self) -> dict:
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(10)
        self.conn.close()
        self.lifeline.close()
        out = self.outcome or {"kind": "died", "exitcode": self.proc.exitcode, "phase": self.phase}
        out.setdefault("setup_s", self.setup_s)
        out.setdefault("prepare_s", self.prepare_s)
        if "plan_started_monotonic" in out:
            out["cold_setup_s"] = float(out["plan_started_monotonic"]) - self.t_start
        out["trial_wall_s"] = time.monotonic() - self.t_start
        out["host"] = socket.gethostname()
        try:
            with open(self.log_path, "rb") as fh:
                fh.seek(0, os.SEEK_END)
                fh.seek(max(0, fh.tell() - LOG_TAIL_BYTES))
                out["log"] = fh.read().decode(errors="replace")
        except OSError:
            out["log"] = ""
        try:
            os.unlink(self.log_path)
        except OSError:
            pass
        return out


def run_isolated(specs: list[TrialSpec], workers: int, on_outcome: Callable[[TrialSpec, dict], None], *,
                 mode: str = "trial", tick: Callable[[int], None] | None = None) -> None:
    """Run each spec in its own process, at most ``workers`` at a time, hard-killing overruns.

    ``on_outcome(spec, outcome)`` is called in this process as each trial ends; ``tick(n_running)``
    about once a second (for a live progress bar).
    """
    ctx = _mp_context()
    _clean_stale_logs()
    pending = deque(specs)
    running: list[_TrialProcess] = []
    try:
        while pending or running:
            while pending and len(running) < workers:
                running.append(_TrialProcess(ctx, pending.popleft(), mode))
            wait_s = min(1.0, max(0.0, min(t.deadline for t in running) - time.monotonic()))
            ready = set(mp_connection.wait([t.conn for t in running], timeout=wait_s))
            for t in list(running):
                if t.conn in ready:
                    t.on_readable()
                if t.outcome is None and time.monotonic() >= t.deadline:
                    t.kill()
                if t.outcome is not None:
                    running.remove(t)
                    on_outcome(t.spec, t.close())
            if tick is not None:
                tick(len(running))
    finally:
        for t in running:
            t.kill()
            t.close()


# --- turning an outcome into a result row -----------------------------------------------------
def _signal_name(code: int | None) -> str:
    if code is None or code >= 0:
        return f"exit code {code}"
    try:
        return f"signal {signal.Signals(-code).name}"
    except ValueError:
        return f"signal {-code}"


def _artefact_stem(spec: TrialSpec) -> str:
    scenario = re.sub(r"[^\w.-]", "_", spec.scenario.name if spec.scenario else "-")
    planner = re.sub(r"[^\w.-]", "_", spec.planner)
    return f"{planner}/{scenario}_{spec.trial:03d}"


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
                if tts <= spec.budget_s:
                    row["status"], row["success"] = "solved", True
                else:
                    row["status"] = "late"
                    row["error"] = f"solution found at {tts:.3f} s, after the {spec.budget_s:g} s budget"
        else:
            row["status"] = "failed"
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


def execute_trial(spec: TrialSpec) -> tuple[dict[str, Any], dict[str, bytes]]:
    """Run one isolated trial and finish it here (the body of a Ray task)."""
    box: list[dict] = []
    run_isolated([spec], 1, lambda _s, out: box.append(out))
    return finish_trial_safely(spec, box[0])


def crash_row(spec: TrialSpec, error: str) -> dict[str, Any]:
    """The row of a trial whose supervisor itself failed (e.g. a lost Ray node)."""
    return {"robot": spec.robot, "planner": spec.planner, "scenario": spec.scenario.name,
            "trial": spec.trial, "seed": spec.seed, "status": "crash", "success": False, "valid": None,
            "time_limit_s": spec.budget_s, "params": json.dumps(spec.params, sort_keys=True),
            "error": error, "finished_at": now_iso()}


# --- probing planners -------------------------------------------------------------------------
@dataclass
class ProbeResult:
    """Whether a planner can be built here: its params, or why not."""

    name: str
    ok: bool
    params: dict = field(default_factory=dict)
    missing_module: str | None = None
    error: str = ""


def probe_planners(names: list[str], params: dict[str, dict], plugins: tuple[str, ...] = (),
                   workers: int = 1) -> dict[str, ProbeResult]:
    """Build each planner once in a throw-away process: finds missing optional dependencies
    without importing them into the harness, and reads the parameters each one runs with."""
    specs = [TrialSpec("", n, None, 0, 0, 1.0, 1.0, dict(params.get(n, {})), tuple(plugins),
                       setup_timeout_s=120.0) for n in names]
    out: dict[str, ProbeResult] = {}

    def done(spec: TrialSpec, outcome: dict) -> None:
        kind = outcome.get("kind")
        if kind == "probe":
            out[spec.planner] = ProbeResult(spec.planner, True, outcome.get("params", {}))
        elif kind == "error":
            out[spec.planner] = ProbeResult(spec.planner, False, missing_module=outcome.get("missing_module"),
                                            error=str(outcome.get("error")))
        else:
            out[spec.planner] = ProbeResult(spec.planner, False, error=f"building it failed ({kind})")

    run_isolated(specs, max(1, workers), done, mode="probe")
    return out


# --- a whole benchmark ------------------------------------------------------------------------
@dataclass
class BenchConfig:
    """One ``ditree-bench run``: what to run and where the results go."""

    robot: str
    planners: list[str]
    scenarios: list[Scenario]
    trials: int
    time_limit_s: float
    out_dir: Path
    workers: int = 1
    backend: str = "local"
    address: str | None = None
    plot: bool = False
    plugins: tuple[str, ...] = ()
    params: dict[str, dict] = field(default_factory=dict)
    grace_s: float | None = None
    planner_params: dict[str, dict] = field(default_factory=dict)  # filled from the probes
    command_line: str = ""


class _Progress:
    """A tqdm bar with trials done, successes so far and an upper bound on the time left."""

    def __init__(self, total: int, cfg: BenchConfig, enabled: bool):
        self.total, self.cfg = total, cfg
        self.done = self.solved = self.invalid = 0
        self.started = time.monotonic()
        self.bar = None
        self.enabled = enabled
        if enabled and total and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="trial", dynamic_ncols=True, file=sys.stderr,
                            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]")
            self._postfix(0)

    def _left_s(self, running: int) -> float:
        per = self.cfg.time_limit_s + 1.0
        workers = max(1, self.cfg.workers)
        pending = self.total - self.done - running
        return (pending * per + running * per / 2) / workers

    def _postfix(self, running: int) -> None:
        left = self._left_s(running)
        self.bar.set_postfix_str(f"solved {self.solved}/{self.done}, invalid {self.invalid}, "
                                 f"<= {_fmt_duration(left)} left", refresh=False)
        self.bar.refresh()

    def tick(self, running: int) -> None:
        if self.bar is not None:
            self._postfix(running)

    def row(self, row: dict, running: int = 0) -> None:
        self.done += 1
        self.solved += bool(row.get("success"))
        self.invalid += row.get("valid") is False
        if self.bar is not None:
            self._postfix(running)
            self.bar.update(1)
        elif self.enabled:
            t = row.get("time_to_solution_s")
            tt = f" in {t:.2f} s" if row.get("success") and t is not None else ""
            print(f"[{self.done}/{self.total}] {row['planner']} {row['scenario']} #{row['trial']}: "
                  f"{row['status']}{tt}", file=sys.stderr, flush=True)

    def write(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _fmt_duration(s: float) -> str:
    s = int(round(s))
    if s >= 3600:
        return f"{s // 3600}h{(s % 3600) // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def _run_ray(specs: list[TrialSpec], cfg: BenchConfig, on_result: Callable, progress: _Progress) -> None:
    try:
        import ray
    except ImportError:
        raise RuntimeError("the ray backend needs ray: pip install 'ditree[ray]'") from None
    started_here = False
    if not ray.is_initialized():
        if cfg.address:
            ray.init(address=cfg.address, logging_level="WARNING")
        else:
            ray.init(num_cpus=max(1, cfg.workers), include_dashboard=False, _node_ip_address="127.0.0.1",
                     object_store_memory=200 * 2**20, logging_level="WARNING")
        started_here = True
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(execute_trial)
        refs = {task.remote(spec): spec for spec in specs}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for ref in ready:
                spec = refs.pop(ref)
                try:
                    row, files = ray.get(ref)
                except Exception as exc:  # noqa: BLE001  (a lost node or worker: one trial)
                    row, files = crash_row(spec, f"ray task failed: {type(exc).__name__}: {exc}"[:2000]), {}
                on_result(row, files, len(pending))
            progress.tick(min(len(pending), max(1, cfg.workers)))
    finally:
        for ref in list(refs):
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()


def run_benchmark(cfg: BenchConfig, *, progress: bool = True) -> dict[str, int]:
    """Run every (planner, scenario, trial) not yet in ``cfg.out_dir``; returns counts by status.

    Rows are written as trials end. Rerunning with the same folder resumes: finished trials are
    skipped, unfinished ones are run again.
    """
    for name, value, low in (("time limit", cfg.time_limit_s, 0.0), ("grace", cfg.grace_s, None)):
        if value is None and low is None:
            continue
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value <= MAX_SECONDS
                and (value > 0 if low == 0.0 else value >= 0)):
            raise ValueError(f"the {name} must be a number of seconds {'> 0' if low == 0.0 else '>= 0'} "
                             f"and at most {MAX_SECONDS:g}, got {value!r}")
    specs = expand_trials(cfg.robot, cfg.planners, cfg.scenarios, cfg.trials, cfg.time_limit_s,
                          params=cfg.params, plugins=cfg.plugins, plot=cfg.plot, grace_s=cfg.grace_s)
    counts: dict[str, int] = {}
    with ResultStore(cfg.out_dir) as store:
        todo = [s for s in specs if s.key not in store.done]
        entry = {
            "started_at": now_iso(), "command_line": cfg.command_line or " ".join(sys.argv),
            "machine": machine_info(),
            "config": {"robot": cfg.robot, "planners": cfg.planners,
                       "scenarios": [dataclasses.asdict(s) for s in cfg.scenarios], "trials": cfg.trials,
                       "time_limit_s": cfg.time_limit_s, "grace_s": specs[0].grace_s if specs else None,
                       "workers": cfg.workers, "backend": cfg.backend, "address": cfg.address,
                       "plot": cfg.plot, "plugins": list(cfg.plugins), "params": cfg.params},
            "planner_params": cfg.planner_params,
            "trials_total": len(specs), "trials_already_done": len(specs) - len(todo),
        }
        run_index = store.record_run(entry)
        bar = _Progress(len(todo), cfg, progress)
        if len(specs) != len(todo):
            bar.write(f"resuming {cfg.out_dir}: {len(specs) - len(todo)} of {len(specs)} trials already "
                      f"done, {len(todo)} to run")

        def on_result(row: dict, files: dict[str, bytes], running: int = 0) -> None:
            for rel, data in files.items():
                store.write_file(rel, data)
            store.append(row)
            counts[row["status"]] = counts.get(row["status"], 0) + 1
            if row.get("valid") is False:
                bar.write(f"INVALID SOLUTION: {row['planner']} on {row['scenario']} trial {row['trial']} "
                          f"claimed success but the validator rejected it: {row.get('validation')}")
            elif row["status"] == "crash":
                bar.write(f"crash: {row['planner']} on {row['scenario']} trial {row['trial']}: "
                          f"{row.get('error')}")
            bar.row(row, running)

        interrupted = False
        try:
            if cfg.backend == "ray":
                _run_ray(todo, cfg, on_result, bar)
            elif cfg.backend == "local":
                state = {"running": 0}

                def on_outcome(spec: TrialSpec, outcome: dict) -> None:
                    row, files = finish_trial_safely(spec, outcome)
                    on_result(row, files, state["running"])

                def tick(n: int) -> None:
                    state["running"] = n
                    bar.tick(n)

                run_isolated(todo, max(1, cfg.workers), on_outcome, tick=tick)
            else:
                raise ValueError(f"unknown backend {cfg.backend!r}; use 'local' or 'ray'")
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            bar.close()
            store.update_run(run_index, finished_at=now_iso(), interrupted=interrupted, counts=counts)
            if interrupted:
                print(f"interrupted: finished trials are saved in {store.path}; rerun the same command "
                      f"to resume", file=sys.stderr)
    return counts
