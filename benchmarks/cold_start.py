"""Cold start in fresh processes: the policy load (graph against torch), and where a trial's set-up goes.

    python -m benchmarks.cold_start [--robots car,ant] [--repeats 5]

Each measurement is a new Python process that imports numpy and ``ditree_envs`` first (a planner
process has them anyway), then times, with ``time.perf_counter``:

* ``load``: ``FlowSampler(robot=R)`` with the default backend, the way DiTree and DP load their
  policy (``policy_load_s`` in results.csv): import of the learning modules, the SHA-256 check of
  the weights file and the ONNX Runtime session on the shipped graph;
* ``load_torch``: the same with ``backend="onnxruntime"``, i.e. what a checkpoint without a current
  graph costs: importing torch, reading the weights and exporting the network in memory;
* ``first_call``: one batch-8 policy call after the graph load (the session's first run).

It also reports whether torch was imported in the graph case. Medians over ``--repeats`` processes
are printed; the target is a ``load`` median of at most 0.3 s for every robot.

    python -m benchmarks.cold_start --breakdown [--robot car] [--planners ditree,rrt-uniform]
                                    [--scenarios ValSmall,ValLarge] [--repeats 5]

``--breakdown`` shows where a ``ditree-bench run`` trial's cold start goes. Each repeat runs every
planner on every scenario (interleaved, one at a time) through the benchmark's own trial
supervisor (:func:`benchmarks.pool.run_isolated`: a fresh ``spawn`` process per trial), and splits
``cold_setup_s`` (spawn to plan start, all of it counted) into the child's phases, from the
monotonic marks the trial process sends back:

* ``spawn``: interpreter start, the ``spawn`` bootstrap, the re-import of the parent's main module
  (this module imports :mod:`benchmarks.cli` so that it is the same as a ``ditree-bench`` child's)
  and the unpickling of the trial spec (which imports ``benchmarks.trials`` and ``ditree_envs``);
* ``imports``: plugins and ``planners.base``; ``env``: the robot's env module (gymnasium, the
  kernels);
* ``problem``: env, reset, planning problem (with the numba kernels: numba's first dispatch, its
  typing set-up, the cache loads and its BLAS probe, which imports ``scipy.linalg``);
* ``planner``: the planner's module and constructor; ``prepare``: the policy load;
* ``to plan``: the rest up to the plan's start; the phases add up to ``cold_setup`` (``cold_setup_s``);
* ``setup_cpu``: the trial process's CPU time up to then (interpreter start included): on a shared
  machine it moves far less with the load than the wall times do;
* ``tts``: the planner's own time to solution; ``cold``: ``cold_setup`` + ``tts``.

With them, in the same stretch of time: ``python -c pass`` (interpreter start and ``site``), and the
third-party floor: a fresh process that only imports numpy, gymnasium and onnxruntime, the part of
a car trial's set-up that no change to this project's code removes (with the C kernels; before them
the floor had numba, its first dispatch and scipy too: docs/speed.md, section 6).

Then, per planner, the import time by top-level package (``-X importtime`` self times, summed) of
one process that does the trial child's steps up to the plan, and whether the heavy optional
packages (torch, casadi, matplotlib, mujoco, pandas, ompl) were imported by the real trials.
Use validation scenarios only.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter

from . import cli  # noqa: F401  (a --breakdown trial re-imports this module as a ditree-bench child does cli)

_CHILD = r"""
import json, sys, time
import numpy as np
import ditree_envs  # noqa: F401  (a planner process has it imported already)
robot, backend = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
from planners.learning.sampler import FlowSampler
kw = {} if backend == "auto" else {"backend": backend}
s = FlowSampler(robot=robot, **kw)
t1 = time.perf_counter()
p = s.policy
obs = {"local_map": np.zeros((8, p.cfg.map_size, p.cfg.map_size)),
       "robot_obs": np.zeros((8, len(p.norm.robot_obs_mean))), "prev_action": np.zeros((8, p.cfg.action_dim)),
       "rel_goal": np.ones((8, 2))}
p.predict_action(obs, rng=np.random.default_rng(0))
t2 = time.perf_counter()
print(json.dumps({"load": t1 - t0, "first_call": t2 - t1, "backend": p.backend,
                  "torch_imported": "torch" in sys.modules}))
"""


def measure(robot: str, backend: str) -> dict:
    env = {"OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    out = subprocess.run([sys.executable, "-c", _CHILD, robot, backend], capture_output=True, text=True,
                         env={**os.environ, **env}, timeout=300)
    if out.returncode:
        raise RuntimeError(f"{robot}/{backend}: {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


#: Phases of ``--breakdown``: (label, mark it ends at); each starts where the previous one ended.
PHASES = (("spawn", "entered"), ("imports", "imported"), ("env", "env_imported"), ("problem", "problem"),
          ("planner", "planner"), ("prepare", "prepared"), ("to plan", "plan_started"))
#: Packages a car trial does not need; --breakdown reports whether the trials imported them.
HEAVY = ("torch", "casadi", "matplotlib", "mujoco", "pandas", "ompl")

_IMPORTTIME_CHILD = r"""
import sys
import benchmarks.cli  # noqa: F401  (a trial process re-imports the supervisor's main module)
import benchmarks.trial_process  # noqa: F401
from benchmarks.trials import make_problem
from ditree_envs.scenarios import get_scenario
from planners.base import make_planner, prepare_planner
robot, planner, scenario = sys.argv[1:4]
problem = make_problem(robot, get_scenario(scenario, robot), 0)
prepare_planner(make_planner(planner), problem)
"""


#: The third-party floor of a car DiTree trial: the imports of the packages it runs on, with none
#: of this project's code (its kernels are the C extension, ditree_envs.kernels; where they fall
#: back to numba, numba's import and first dispatch come on top, which the breakdown's ``problem``
#: column shows).
_FLOOR_CHILD = r"""
import time
t0 = time.perf_counter()
import numpy as np  # noqa: F401
import gymnasium  # noqa: F401
import onnxruntime  # noqa: F401
print(time.perf_counter() - t0, time.process_time())
"""


class _Floor:
    """Fresh processes running :data:`_FLOOR_CHILD` from a scratch folder (the first fills its cache)."""

    def __init__(self, folder: str):
        from pathlib import Path

        self.script = Path(folder) / "floor_probe.py"
        self.script.write_text(_FLOOR_CHILD)
        self.env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1",
                    "NUMBA_NUM_THREADS": "1"}
        self.run()

    def run(self) -> tuple[float, float]:
        """One process's floor [s]: wall time from its first import on, and its CPU time (interpreter
        start included, as the trials' ``setup_cpu``)."""
        out = subprocess.run([sys.executable, str(self.script)], capture_output=True, text=True, check=True,
                             env=self.env, timeout=300)
        wall, cpu = out.stdout.split()
        return float(wall), float(cpu)


def phases(outcome: dict) -> dict[str, float]:
    """A trial outcome's cold start split into :data:`PHASES` [s], plus ``cold_setup``, ``tts`` and
    ``cold`` (``nan`` where a mark is missing, e.g. a trial that failed)."""
    marks = dict(outcome.get("setup_marks") or {})
    if "plan_started_monotonic" in outcome:
        marks["plan_started"] = outcome["plan_started_monotonic"]
    out, prev = {}, outcome.get("spawned_monotonic")
    for label, mark in PHASES:
        t = marks.get(mark)
        out[label] = t - prev if t is not None and prev is not None else float("nan")
        prev = t if t is not None else prev
    res = outcome.get("result") or {}
    out["cold_setup"] = float(outcome.get("cold_setup_s", float("nan")))
    out["setup_cpu"] = float(outcome.get("setup_cpu_s", float("nan")))
    out["tts"] = float(res.get("time_to_solution_s", float("nan"))) if res.get("success") else float("nan")
    out["cold"] = out["cold_setup"] + out["tts"]
    return out


def _median(values) -> float:
    vals = [v for v in values if v == v]
    return statistics.median(vals) if vals else float("nan")


def _interpreter_start() -> float:
    """Wall time of one ``python -c pass`` (interpreter and ``site``) [s]."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    return time.perf_counter() - t


def import_self_times(robot: str, planner: str, scenario: str) -> dict[str, float]:
    """``-X importtime`` self times [s] summed by top-level package, of one process doing a trial
    child's steps up to the plan (the parent's main module, the trial code, problem, planner, prepare)."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    cmd = [sys.executable, "-X", "importtime", "-c", _IMPORTTIME_CHILD, robot, planner, scenario]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    if out.returncode:
        raise RuntimeError(f"{planner}: {out.stderr.strip()[-2000:]}")
    by_pkg: Counter = Counter()
    for line in out.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+\d+ \| \s*([\w.]+)", line)
        if m:
            by_pkg[m[2].split(".")[0]] += int(m[1]) * 1e-6
    return dict(by_pkg)


def breakdown(robot: str, planners: list[str], scenarios: list[str], repeats: int, budget_s: float) -> int:
    """Print the cold-start breakdown (see the module docstring); returns 0 if every trial ran."""
    from ditree_envs.scenarios import get_scenario

    from .pool import run_isolated
    from .trials import expand_trials

    scs = [get_scenario(name, robot) for name in scenarios]
    rows: dict[str, list[dict]] = {p: [] for p in planners}
    modules: dict[str, set] = {p: set() for p in planners}
    failed = 0

    def on_outcome(spec, outcome):
        nonlocal failed
        if outcome.get("kind") != "result":
            failed += 1
            print(f"  {spec.label}: {outcome.get('kind')} {outcome.get('error', '')}", file=sys.stderr)
            return
        rows[spec.planner].append(phases(outcome))
        modules[spec.planner].update(outcome.get("modules") or ())

    interp, floor = [], []
    with tempfile.TemporaryDirectory() as scratch:
        probe = _Floor(scratch)
        for r in range(repeats):  # repeat outermost: planners interleaved, trial r's seeds for all
            specs = [s for s in expand_trials(robot, planners, scs, r + 1, budget_s) if s.trial == r]
            run_isolated(specs, 1, on_outcome)
            interp.append(_interpreter_start())  # both in the same stretch of time as the trials
            floor.append(probe.run())
    interp = statistics.median(interp)
    floor_wall, floor_cpu = (statistics.median(f[i] for f in floor) for i in (0, 1))
    cols = [label for label, _ in PHASES] + ["cold_setup", "setup_cpu", "tts", "cold"]
    print(f"{robot}: medians over {repeats} repeats x {len(scs)} scenarios ({', '.join(scenarios)}) "
          f"of fresh trial processes [s]; python -c pass: {interp:.3f}; third-party floor (numpy, "
          f"gymnasium, onnxruntime imports): "
          f"{floor_wall:.3f} wall, {floor_cpu:.3f} CPU")
    print(f"{'planner':12} {'n':>3} " + " ".join(f"{c:>10}" for c in cols))
    for p in planners:
        med = {c: _median(row[c] for row in rows[p]) for c in cols}
        print(f"{p:12} {len(rows[p]):3d} " + " ".join(f"{med[c]:10.3f}" for c in cols))
    print("\nimport self time by top-level package, one process doing the child's steps up to the plan "
          f"(-X importtime, median of {repeats}) [s]:")
    for p in planners:
        runs = [import_self_times(robot, p, scenarios[0]) for _ in range(repeats)]
        med = {k: _median(run.get(k, 0.0) for run in runs) for k in {k for run in runs for k in run}}
        total = _median(sum(run.values()) for run in runs)
        top = ", ".join(f"{k} {v:.3f}" for k, v in sorted(med.items(), key=lambda kv: -kv[1])[:12])
        print(f"  {p}: total {total:.3f}: {top}")
        heavy = [h for h in HEAVY if h in modules[p]]
        print(f"  {p}: heavy packages imported by the trials: {', '.join(heavy) or 'none'} "
              f"(of {', '.join(HEAVY)}); kernels: {'numba' if 'numba' in modules[p] else 'C'}, scipy "
              f"{'imported' if 'scipy' in modules[p] else 'not imported'}")
    return 0 if not failed else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="car,ant", help="comma-separated robots (default car,ant)")
    p.add_argument("--repeats", type=int, default=5, help="fresh processes per measurement (default 5)")
    p.add_argument("--breakdown", action="store_true",
                   help="where a benchmark trial's cold start goes (see the module docstring)")
    p.add_argument("--robot", default="car", help="--breakdown: the robot (default car)")
    p.add_argument("--planners", default="ditree,rrt-uniform",
                   help="--breakdown: planners (default ditree,rrt-uniform)")
    p.add_argument("--scenarios", default="ValSmall,ValLarge",
                   help="--breakdown: validation scenarios (default ValSmall,ValLarge)")
    p.add_argument("--time-limit", type=float, default=20.0,
                   help="--breakdown: each trial's budget [s] (default 20)")
    args = p.parse_args(argv)
    if args.breakdown:
        return breakdown(args.robot, [x for x in args.planners.split(",") if x],
                         [x for x in args.scenarios.split(",") if x], args.repeats, args.time_limit)
    ok = True
    print(f"{'robot':6} {'backend':12} {'load median [s]':>16} {'min':>7} {'max':>7} {'1st call [s]':>13} "
          f"torch imported")
    for robot in [r for r in args.robots.split(",") if r]:
        for backend in ("auto", "onnxruntime"):
            runs = [measure(robot, backend) for _ in range(args.repeats)]
            loads = [r["load"] for r in runs]
            med = statistics.median(loads)
            label = runs[0]["backend"] if backend == "auto" else "torch+export"
            print(f"{robot:6} {label:12} {med:16.3f} {min(loads):7.3f} {max(loads):7.3f} "
                  f"{statistics.median(r['first_call'] for r in runs):13.4f} "
                  f"{sum(r['torch_imported'] for r in runs)}/{len(runs)}")
            if backend == "auto":
                ok &= med <= 0.3 and runs[0]["backend"] == "graph"
    print("target (graph load median <= 0.3 s, no torch): " + ("met" if ok else "NOT met"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
