"""Tune a baseline planner's settings on the validation scenarios (never on the test scenarios
or the OOD suites).

Runs one planner configuration on ValSmall, ValLarge and ValXL (or on the scenarios of
``--scenario-file``, which must use neither a test map nor an OOD suite's) for a few seeds, with a
single worker so that the machine's other core stays free -- a fresh worker process per trial for
the OMPL planners (OMPL objects are not picklable and OMPL's RNG is process-global) -- and prints
success, time to solution and path length per scenario, and the share solved by 1, 2, 5 and 10 s.
Seeds start at 1000, far from the benchmark's test seeds.

Example::

    python -m benchmarks.tune_baselines rrt --set max_steps=64 --set goal_bias=0.1 --seeds 5
    python -m benchmarks.tune_baselines ditree --robot ant --set execute_steps=4 --budget 60
    python -m benchmarks.tune_baselines ditree --scenario-file benchmarks/tuning_scenarios_car.csv
"""

from __future__ import annotations

import argparse
import ast
import json
import multiprocessing as mp
import statistics
import sys
import time

from ditree_envs.maze import MapError
from ditree_envs.robots import robot_names
from ditree_envs.scenarios import (
    TEST_ORDER,
    VALIDATION_ORDER,
    Scenario,
    get_scenario,
    read_scenario_file,
    scenario_split,
)
from ditree_envs.suites import OOD_SEEDS, ood_scenario_names, suite_reference

SEED0 = 1000
OMPL_PLANNERS = {"rrt", "sst"}  # may run on OMPL


def _trial(args: tuple[str, dict, Scenario, int, float, str]) -> dict:
    planner_name, params, scenario, seed, budget, robot = args
    import numpy as np

    from benchmarks.runner import make_problem
    from planners import make_planner

    problem = make_problem(robot, scenario, seed=0)
    planner = make_planner(planner_name, **params)
    t0, c0 = time.perf_counter(), time.process_time()
    res = planner.plan(problem, budget, seed)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    length = float(np.linalg.norm(np.diff(res.states[:, :2], axis=0), axis=1).sum()) if res.success else None
    ok = res.success
    if ok:  # trust nothing: re-simulate and re-check
        sim = problem.propagate(problem.start[None], res.actions[None])[0]
        ok = bool(np.allclose(sim, res.states, atol=1e-9) and problem.is_valid(sim).all()
                  and problem.goal_reached(sim[-1:])[0])
    return {"scenario": scenario.name, "seed": seed, "success": ok, "tts": res.time_to_solution_s,
            "wall": wall, "cpu": cpu, "length": length,
            "steps": res.extra.get("propagation_steps"), "tree": res.tree_size, "iterations": res.iterations,
            "impl": res.implementation, "split": {k: round(v, 3) for k, v in res.time_split.items()}}


def _quantile(values: list[float], q: float) -> float:
    """The ``q`` quantile by the nearest-rank rule (inf-safe, unlike interpolation)."""
    v = sorted(values)
    return v[min(len(v) - 1, max(0, int(-(-q * len(v) // 1)) - 1))]


def _parse_value(text: str):
    """A Python literal (``True``, ``1.0``, ``'x'``), else JSON (``true``, ``null``, as
    ``ditree-bench --param`` takes), else the text itself."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        pass
    try:
        return json.loads(text)
    except ValueError:
        return text


def _grid_key(sc: Scenario) -> tuple:
    """A scenario's map by content (its shape and cells), whatever its name."""
    grid = sc.maze().grid
    return grid.shape, grid.tobytes()


def reporting_only(chosen: list[Scenario], robot: str) -> str | None:
    """Why ``chosen`` must not be used to choose settings (scenarios on a test map, or from an
    OOD suite or its seeds), or None when it may."""
    tests = scenario_split("test", robot=robot)
    test_maps = {sc.map_name for sc in tests}
    test_grids = {_grid_key(sc) for sc in tests}  # a test map copied under another name, too
    bad = [sc.name for sc in chosen if sc.map_name in test_maps or _grid_key(sc) in test_grids]
    if bad:
        return f"{bad} are on test maps; tune on the validation mazes only"
    bad = ood_scenario_names(chosen)
    if bad:
        return (f"{bad} belong to an OOD suite (or are on maps generated from the OOD seeds "
                f"{OOD_SEEDS[0]}-{OOD_SEEDS[1] - 1}); suites are for reporting, never for tuning: "
                f"tune on the validation mazes or the generated validation split")
    return None


def tuning_scenarios(robot: str, scenario_files=(), builtin: bool = True) -> list[Scenario]:
    """The robot's validation scenarios (unless ``builtin`` is False) plus those of
    ``scenario_files``; raises ValueError when there are none, or when any of them is on a test
    map or from an OOD suite (:func:`reporting_only`)."""
    chosen = list(scenario_split("validation", robot)) if builtin else []
    for f in scenario_files:
        chosen += read_scenario_file(f)
    if not chosen:
        raise ValueError("no scenarios: keep the validation scenarios or give --scenario-file")
    why = reporting_only(chosen, robot)
    if why:
        raise ValueError(why)
    return chosen


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("planner")
    ap.add_argument("--robot", choices=robot_names(), default="car")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a planner tunable (repeatable)")
    ap.add_argument("--scenarios", nargs="+", default=VALIDATION_ORDER)
    ap.add_argument("--scenario-file", help="tune on this scenario table instead (e.g. "
                    "benchmarks/tuning_scenarios_car.csv: harder queries on the validation mazes); "
                    "its maps must not be test maps")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--budget", type=float, default=30.0)
    ap.add_argument("--json", help="append one JSON line per trial to this file")
    a = ap.parse_args(argv)
    if a.scenario_file:
        try:
            chosen = read_scenario_file(a.scenario_file, split="tuning")
        except MapError as exc:
            ap.error(str(exc))
        why = reporting_only(chosen, a.robot)
        if why:
            ap.error(f"{a.scenario_file}: {why}")
    else:
        bad = [s for s in a.scenarios if s in TEST_ORDER]
        if bad:
            ap.error(f"{bad} are test scenarios; tune on the validation scenarios only")
        bad = [s for s in a.scenarios if suite_reference(s)]
        if bad:
            ap.error(f"{bad} name OOD suites; suites are for reporting, never for tuning: tune on the "
                     f"validation scenarios only")
        chosen = [get_scenario(s, robot=a.robot) for s in a.scenarios]
    params = {}
    for kv in a.set:
        k, _, v = kv.partition("=")
        params[k] = _parse_value(v)
    jobs = [(a.planner, params, sc, SEED0 + k, a.budget, a.robot)
            for sc in chosen for k in range(a.seeds)]
    ctx = mp.get_context("spawn")
    rows = []
    # OMPL's RNG is process-global and its objects unpicklable: a fresh process per OMPL trial
    fresh = 1 if a.planner in OMPL_PLANNERS else None
    with ctx.Pool(1, maxtasksperchild=fresh) as pool:
        for r in pool.imap(_trial, jobs):
            rows.append(r)
            if a.json:
                with open(a.json, "a") as fh:
                    fh.write(json.dumps({"planner": a.planner, "params": params, **r}) + "\n")
    print(f"{a.planner} {params} budget {a.budget:g}s  impl: {rows[0]['impl']}")
    all_t, all_c = [], []
    for sc in [c.name for c in chosen]:
        rs = [r for r in rows if r["scenario"] == sc]
        ok = [r for r in rs if r["success"]]
        ts = [r["tts"] for r in ok]
        all_t += ts + [float("inf")] * (len(rs) - len(ok))
        all_c += [r["cpu"] for r in ok] + [float("inf")] * (len(rs) - len(ok))
        med_t = statistics.median(ts) if ts else float("nan")
        mean_t = statistics.mean(ts) if ts else float("nan")
        med_l = statistics.median(r["length"] for r in ok) if ok else float("nan")
        med_n = statistics.median(r["tree"] for r in rs)
        med_c = statistics.median(r["cpu"] for r in ok) if ok else float("nan")
        print(f"  {sc:9s} success {len(ok)}/{len(rs)}  median t {med_t:6.2f}s (cpu {med_c:6.2f}s)  "
              f"mean t {mean_t:6.2f}s  median length {med_l:6.1f} m  median tree {med_n:.0f}")
    print(f"  {'all':9s} median t (failures = inf) {statistics.median(all_t):.2f}s, "
          f"cpu {statistics.median(all_c):.2f}s; success {sum(r['success'] for r in rows)}/{len(rows)}")
    by = ", ".join(f"{sum(t <= b for t in all_t) / len(all_t):.0%} by {b:g} s"
                   for b in (1, 2, 5, 10) if b < a.budget)
    print(f"  {'all':9s} {by}; 90th percentile t {_quantile(all_t, 0.9):.2f}s")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
