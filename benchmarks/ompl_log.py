"""``ditree-bench export DIR --ompl-log FILE``: results in OMPL's benchmark log format.

OMPL's ``ompl_benchmark_statistics`` turns such logs into its SQLite database, which Planner Arena
plots next to any other OMPL benchmark. A log holds one experiment (one planning problem) with
any number of planners, so each scenario becomes one log file: ``FILE`` itself when the results
hold a single scenario, else ``<FILE stem>.<scenario>.log`` beside it. Written from the format's
published grammar (preamble, then per planner its settings, run property names and one line of
``value; `` per run, then, for a planner whose trials record a ``cost_history``, its progress
properties ``time REAL`` and ``best cost REAL`` with one line of ``t,cost,;`` samples per run,
then ``.``).
"""

from __future__ import annotations

import json
import math
import re
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .cost_history import best_at, decode_history
from .store import read_results, read_sidecar

#: OMPL's PlannerStatus names, in its enum order (stored in the database's ``enums`` table).
OMPL_STATUS = ["Unknown status", "Invalid start", "Invalid goal", "Unrecognized goal type", "Timeout",
               "Approximate solution", "Exact solution", "Crash", "Abort", "Infeasible"]
#: Our trial status -> OMPL status index. An invalid solution is no OMPL status; it is logged
#: as "Unknown status" with ``solved = 0`` and ``correct solution = 0``.
STATUS_TO_OMPL = {"solved": 6, "failed": 4, "timeout": 4, "late": 4, "crash": 7, "invalid": 0}


def _num(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _real(v: Any) -> str:
    f = _num(v)
    return "" if not math.isfinite(f) else format(f, ".9g")


def _int(v: Any) -> str:
    f = _num(v)
    return "" if not math.isfinite(f) else str(int(f))


def _bool(v: Any) -> str:
    return "" if v is None else ("1" if v else "0")


def _time(r: dict) -> str:
    """OMPL's ``time``: seconds spent planning (to the solution when solved)."""
    if r["success"]:
        return _real(r["time_to_solution_s"])
    wall = _num(r.get("plan_wall_s"))
    return _real(wall if math.isfinite(wall) else r["time_limit_s"])


#: (property name, OMPL type, value of a results row)
RUN_PROPERTIES: list[tuple[str, str, Callable[[dict], str]]] = [
    ("time", "REAL", _time),
    ("memory", "REAL", lambda r: _real(r.get("peak_rss_mb"))),
    ("solved", "BOOLEAN", lambda r: _bool(r["success"])),
    ("approximate solution", "BOOLEAN", lambda r: _bool(False if r["valid"] is not None else None)),
    ("correct solution", "BOOLEAN", lambda r: _bool(r["valid"])),
    ("solution difference", "REAL", lambda r: _real(r.get("goal_distance_m"))),
    ("solution length", "REAL", lambda r: _real(r.get("path_length_m"))),
    ("solution clearance", "REAL", lambda r: _real(r.get("min_clearance_m"))),
    ("solution duration", "REAL", lambda r: _real(r.get("path_duration_s"))),
    ("solution segments", "INTEGER", lambda r: _int(r.get("path_steps"))),
    ("control smoothness", "REAL", lambda r: _real(r.get("smoothness"))),
    ("time to solution", "REAL", lambda r: _real(r["time_to_solution_s"]) if r["success"] else ""),
    ("graph states", "INTEGER", lambda r: _int(r.get("tree_size"))),
    ("iterations", "INTEGER", lambda r: _int(r.get("iterations"))),
    ("seed", "INTEGER", lambda r: _int(r.get("seed"))),
    ("trial", "INTEGER", lambda r: _int(r.get("trial"))),
    ("status", "ENUM", lambda r: str(STATUS_TO_OMPL.get(r["status"], 0))),
]


#: The progress properties of a planner with a cost history, in the order of each sample.
PROGRESS_PROPERTIES = [("time", "REAL"), ("best cost", "REAL")]
#: Progress samples per run on a regular grid (like OMPL's own periodic sampling), besides the
#: instants of the improvements themselves.
PROGRESS_SAMPLES = 100


def _progress_end(r: dict) -> float:
    """Where a run's progress samples stop: the end of its planning, at most its budget."""
    limit, wall = _num(r.get("time_limit_s")), _num(r.get("plan_wall_s"))
    ends = [x for x in (limit, wall) if math.isfinite(x)]
    return min(ends) if ends else math.nan


def progress_samples(history: list[list[float]], end_s: float, limit_s: float) -> list[tuple[float, float]]:
    """``(time, best cost)`` samples of a history: every improvement, and the best cost as a step
    function on a regular grid of ``limit_s / PROGRESS_SAMPLES`` from the first solution to
    ``end_s``, so that a plot that pools runs (Planner Arena smooths over all samples) sees the
    plateaus too. No sample before the first solution; times unique and increasing."""
    if not history:
        return []
    first = history[0][0]
    end = max(end_s, history[-1][0]) if math.isfinite(end_s) else history[-1][0]
    step = (limit_s if math.isfinite(limit_s) and limit_s > 0 else end) / PROGRESS_SAMPLES
    times = {t for t, _ in history}
    if step > 0:
        k0 = math.floor(first / step) + 1
        times |= {float(format(k * step, ".9g"))  # as written: no two samples at one time
                  for k in range(k0, int(math.floor(end / step + 1e-9)) + 1)}
    return [(t, best_at(history, t)) for t in sorted(times)]


def _progress_line(r: dict) -> str:
    samples = progress_samples(decode_history(r.get("cost_history")), _progress_end(r),
                               _num(r.get("time_limit_s")))
    return "".join(f"{format(t, '.9g')},{format(c, '.9g')},;" for t, c in samples)


def _token(text: str) -> str:
    """One whitespace-free token (the parser reads names as the line's last token)."""
    return re.sub(r"\s+", "_", str(text).strip()) or "unnamed"


def _one_line(text: Any) -> str:
    return re.sub(r"[\r\n]+", " ", str(text))


def _settings(rows: list[dict]) -> list[str]:
    """A planner's common properties: its parameters and implementation, ``name = value`` lines."""
    out = []
    try:
        params = json.loads(rows[0].get("params") or "{}")
    except json.JSONDecodeError:
        params = {}
    if isinstance(params, dict):
        for k in sorted(params):
            out.append(f"{_one_line(k)} = {_one_line(json.dumps(params[k]))}")
    impl = next((r.get("implementation") for r in rows if r.get("implementation")), "")
    if impl:
        out.append(f"implementation = {_one_line(impl)}")
    metrics = sorted({r.get("cost_metric") for r in rows if r.get("cost_metric")})
    if metrics:  # what the progress property "best cost" measures
        out.append(f"cost metric = {'/'.join(metrics)}")
    return out


def write_experiment(path: Path, robot: str, scenario: str, rows: list[dict], machine: dict) -> None:
    """One scenario's rows (any planners) as one OMPL benchmark log file."""
    planners = list(dict.fromkeys(r["planner"] for r in rows))
    by_planner = defaultdict(list)
    for r in rows:
        by_planner[r["planner"]].append(r)
    limits = [_num(r["time_limit_s"]) for r in rows]
    limit = max((x for x in limits if math.isfinite(x)), default=0.0)
    total = sum(_num(r.get("trial_wall_s")) for r in rows if math.isfinite(_num(r.get("trial_wall_s"))))
    version = (machine.get("packages") or {}).get("ditree") or "0.0.0"
    stamps = sorted(r["finished_at"] for r in rows if r.get("finished_at"))
    started = stamps[0] if stamps else time.strftime("%Y-%m-%dT%H:%M:%S")
    setup = [f"ditree-bench {robot} scenario {scenario}",
             f"robot: {robot}; scenario: {scenario}; time limit per run: {limit:g} s",
             "each run's seed is a stable hash of (scenario, trial), the same for every planner",
             "solved: a solution within the time limit that passed re-simulation (correct solution)"]
    lines = [f"ditree version {_token(version)}",
             f"Experiment {_token(f'ditree_{robot}_{scenario}')}",
             f"Running on {_token(machine.get('hostname') or rows[0].get('host') or 'unknown')}",
             f"Starting at {started.replace('T', ' ')}",
             "<<<|", *setup, "|>>>",
             "<<<|", _one_line(machine.get("cpu") or "unknown CPU"), "|>>>",
             "0 is the random seed",
             f"{limit:g} seconds per run",
             "0 MB per run",
             f"{max(len(v) for v in by_planner.values())} runs per planner",
             f"{total:.3f} seconds spent to collect the data",
             "1 enum type",
             "status|" + "|".join(OMPL_STATUS),
             f"{len(planners)} planners"]
    for p in planners:
        runs = sorted(by_planner[p], key=lambda r: r["trial"])
        settings = _settings(runs)
        lines += [_one_line(p), f"{len(settings)} common properties", *settings,
                  f"{len(RUN_PROPERTIES)} properties for each run",
                  *[f"{name} {kind}" for name, kind, _ in RUN_PROPERTIES],
                  f"{len(runs)} runs"]
        lines += ["".join(f"{value(r)}; " for _, _, value in RUN_PROPERTIES) for r in runs]
        if any(r.get("cost_history") for r in runs):  # OMPL writes the block only for such planners
            lines += [f"{len(PROGRESS_PROPERTIES)} progress properties for each run",
                      *[f"{name} {kind}" for name, kind in PROGRESS_PROPERTIES],
                      f"{len(runs)} runs", *[_progress_line(r) for r in runs]]
        lines.append(".")
    path.write_text("\n".join(lines) + "\n")


def export_ompl_log(out_dir: str | Path, target: str | Path) -> list[Path]:
    """Write the results of ``out_dir`` as OMPL benchmark logs; returns the files written."""
    rows = read_results(out_dir)
    if not rows:
        raise ValueError(f"{out_dir}: no finished trials to export")
    side = read_sidecar(out_dir)
    machine = side["runs"][-1].get("machine", {}) if side.get("runs") else {}
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["robot"], r["scenario"])].append(r)
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for (robot, scenario), sub in groups.items():
        if len(groups) == 1:
            path = target
        else:
            tag = _token(scenario) if len({k[0] for k in groups}) == 1 else f"{robot}.{_token(scenario)}"
            path = target.with_name(f"{target.stem}.{tag}{target.suffix or '.log'}")
        write_experiment(path, robot, scenario, sub, machine)
        written.append(path)
    return written
