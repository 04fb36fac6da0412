"""Compare planner settings by how well their car paths survive execution, on validation maps.

    python -m benchmarks.tune_tracking --scenario-file gen-val/scenarios.csv --seeds 2 \\
        --variant m06=ditree,margin=0.06 --variant m06h10=ditree,margin=0.06,headroom=0.1 \\
        --controllers mpc,pure-pursuit --levels 1,2 --perturbations 2

Each variant plans every (scenario, seed) once in this process (one thread, variants interleaved
on the same queries and seeds); every solved path is then executed on the same perturbed cars
(``benchmarks.tracking.perturbation_seed``, as ``ditree-bench track`` draws them) with each
controller at each perturbation level. It prints, per variant, how many queries were planned
within the budget, the median planning time (an anytime planner's is its whole budget, so the
time to its first path is printed too), the median of each path's closest approach to a wall
and the median planned duration, and per controller and level the share of runs that reached
the goal, the collisions and the mean deviation from the planned path. The scenarios are the
car's validation scenarios plus ``--scenario-file`` tables on validation maps; test maps and OOD
suites are refused (settings are never chosen on them). ``ditree-bench track`` is the tool for
results folders; this one skips the folder and the re-plan, so that settings can be compared
quickly.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict


def plan_and_track(variants: dict[str, tuple[str, dict]], scenarios, seeds: int, budget: float,
                   controllers: list[str], levels: list[float], perturbations: int):
    """``{label: [trial]}``: every (scenario, seed) planned by every variant, each solved path
    executed at once (a long run killed part-way has printed what it measured so far)."""
    from benchmarks.trials import interleaved

    out: dict[str, list[dict]] = defaultdict(list)
    for label, planner, sc, k, seed, problem in interleaved("car", variants, scenarios, seeds):
        t0 = time.perf_counter()
        r = planner.plan(problem, budget, seed)
        took = time.perf_counter() - t0
        row = {"scenario": sc.name, "trial": k, "success": bool(r.success), "time_s": took,
               "runs": {}}
        if r.success:
            row["first_s"] = float(r.time_to_solution_s)
            row["duration_s"] = float(r.path_duration_s)
            row["clearance"] = float(problem.clearance(r.states).min())
            row["runs"] = track_path(problem, r.states, r.actions, sc.name, k, controllers,
                                     levels, perturbations)
        out[label].append(row)
        runs = "; ".join(f"{c} L{lv:g}: {sum(x[0] for x in v)}/{len(v)} reached, "
                         f"{sum(x[1] for x in v)} collided" for (c, lv), v in row["runs"].items())
        done = f"planned in {took:.2f} s, {r.path_duration_s:.2f} s long; {runs}"
        print(f"  {label:>10} {sc.name} #{k}: " + (done if r.success else "no path"), flush=True)
    return out


def track_path(problem, states, actions, scenario: str, trial: int, controllers: list[str],
               levels: list[float], perturbations: int) -> dict[tuple[str, float], list[tuple]]:
    """Execute one path: ``{(controller, level): [(reached, collided, mean deviation)]}``, on the
    perturbed cars ``ditree-bench track`` draws for (scenario, trial)."""
    import numpy as np

    from benchmarks.track_car import execute, make_controller
    from benchmarks.tracking import perturbation_for, perturbation_seed

    base = perturbation_for("car", {})
    out: dict[tuple[str, float], list[tuple]] = defaultdict(list)
    for level in levels:
        pert = base.scaled(level)
        for i in range(perturbations):
            pseed = perturbation_seed(scenario, trial, i)
            for c in controllers:
                ex = execute(problem, states, actions, pert.sample(pseed), make_controller(c))
                out[(c, level)].append((ex.reached, ex.collided, float(np.mean(ex.deviation_m))))
    return out


def summarise(label: str, spec, rows: list[dict], budget: float) -> list[str]:
    solved = [r for r in rows if r["success"]]

    def median(key: str) -> float:
        return statistics.median([r[key] for r in solved]) if solved else float("nan")

    med, first = median("time_s"), median("first_s")
    clear, duration = median("clearance"), median("duration_s")
    tracked: dict[tuple[str, float], list[tuple]] = defaultdict(list)
    for r in solved:
        for key, runs in r["runs"].items():
            tracked[key] += runs
    name, params = spec
    lines = [f"\n=== {label}: {name} {params or '(defaults)'}",
             f"    planned {len(solved)}/{len(rows)} within {budget:g} s; median planning time "
             f"{med:.3f} s (to the first path {first:.3f} s); median min clearance {clear:.3f} m; "
             f"median planned duration {duration:.2f} s",
             f"    {'controller':<13} {'level':>5} {'runs':>5} {'reached':>12} {'collided':>8} "
             f"{'mean dev [m]':>12}"]
    for (c, level), runs in sorted(tracked.items()):
        n = len(runs)
        reached = sum(r[0] for r in runs)
        collided = sum(r[1] for r in runs)
        dev = statistics.fmean(r[2] for r in runs) if runs else float("nan")
        lines.append(f"    {c:<13} {level:>5g} {n:>5} {reached:>5} ({100 * reached / max(n, 1):4.1f} %)"
                     f" {collided:>8} {dev:>12.4f}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", action="append", default=[], required=True,
                   metavar="LABEL=PLANNER[,KEY=VALUE...]", help="a planner and settings (repeatable)")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--budget", type=float, default=30.0)
    p.add_argument("--controllers", default="mpc,pure-pursuit", metavar="LIST")
    p.add_argument("--levels", default="1,2", metavar="LIST", help="perturbation levels (1 = the default)")
    p.add_argument("--perturbations", type=int, default=2, metavar="N",
                   help="perturbed cars per trial and level")
    p.add_argument("--scenario-file", action="append", default=[],
                   help="more scenarios (validation maps only), e.g. a generated validation split")
    p.add_argument("--no-builtin", action="store_true", help="skip the car's validation scenarios")
    args = p.parse_args(argv)
    if args.seeds < 1 or not args.budget > 0 or args.perturbations < 1:
        p.error("--seeds and --perturbations must be >= 1 and --budget > 0")

    import onnxruntime  # noqa: F401  (imported before torch could be)

    from benchmarks.profile_ditree import _variant
    from benchmarks.track_car import CONTROLLERS
    from benchmarks.tune_baselines import _parse_value, tuning_scenarios

    controllers = [c for c in args.controllers.split(",") if c]
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        p.error(f"unknown controller(s) {', '.join(bad) or '(none given)'}; "
                f"choose from {', '.join(CONTROLLERS)}")
    try:
        levels = [float(x) for x in args.levels.split(",") if x]
        scenarios = tuning_scenarios("car", args.scenario_file, builtin=not args.no_builtin)
        variants = dict(_variant(v, _parse_value) for v in args.variant)
    except ValueError as exc:
        p.error(str(exc))
    if any(not lv >= 0 for lv in levels):
        p.error("--levels must be numbers >= 0")
    planned = plan_and_track(variants, scenarios, args.seeds, args.budget, controllers, levels,
                             args.perturbations)
    print(f"\ncar, {len(scenarios)} scenarios x {args.seeds} seeds, budget {args.budget:g} s, one thread; "
          f"{args.perturbations} perturbed car(s) per solved trial and level, the same for every variant")
    for label, rows in planned.items():
        print("\n".join(summarise(label, variants[label], rows, args.budget)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
