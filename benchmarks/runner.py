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

The pieces: :mod:`benchmarks.trials` (the spec, problem, seed and plugins of a trial),
:mod:`benchmarks.trial_process` (the child side), :mod:`benchmarks.pool` (the supervisor),
:mod:`benchmarks.outcomes` (outcome to row) and :mod:`benchmarks.ray_backend`. This module runs a
whole benchmark and re-exports the names of those modules that callers use.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ditree_envs.scenarios import Scenario

from .outcomes import finish_trial, finish_trial_safely
from .pool import run_isolated
from .ray_backend import _run_ray
from .store import ResultStore, machine_info, now_iso
from .trials import MAX_SECONDS, ROBOT_ENVS, TrialSpec, expand_trials, load_plugins, make_problem, trial_seed

#: What callers import from here (the harness's own names and those of its parts they use).
__all__ = ["MAX_SECONDS", "ROBOT_ENVS", "BenchConfig", "ProbeResult", "TrialSpec", "finish_trial",
           "load_plugins", "make_problem", "probe_planners", "run_benchmark", "trial_seed"]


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
                   workers: int = 1, robot: str = "") -> dict[str, ProbeResult]:
    """Build each planner once in a throw-away process: finds missing optional dependencies
    without importing them into the harness, and reads the parameters each one runs with. With
    ``robot``, also checks that the settings can plan for it (:func:`planners.base.check_planner`)."""
    specs = [TrialSpec(robot, n, None, 0, 0, 1.0, 1.0, dict(params.get(n, {})), tuple(plugins),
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
