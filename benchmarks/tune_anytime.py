"""Compare anytime planner settings on validation scenarios: best cost at fixed times.

    python -m benchmarks.tune_anytime --budget 10 --seeds 3 \\
        --variant base=ditree-sst --variant noshortcut=ditree-sst,shortcut=false \\
        --variant sst=sst,anytime=true,cost=duration_s,selection_radius=1.0

Runs every variant in this process (one thread), interleaved trial by trial on the same queries
and seeds, on the robot's validation scenarios (and ``--scenario-file`` tables on validation maps;
test maps and OOD suites are refused: settings are never chosen on them). For each trial it reads
the planner's ``cost_history`` and prints, per variant and scenario, the first-solution time and
cost and the best cost at each ``--at`` time (a trial without a solution by then counts as
missing), then the sum over trials of the best cost at the budget and the median ratio of best to
first. Lower sums are better; compare variants of the same run only (the machine's noise is large).
"""

from __future__ import annotations

import argparse
import math
import statistics
from collections import defaultdict

from ditree_envs.robots import robot_names


def best_at(history: list, t: float) -> float:
    """The best cost reached by time ``t`` (nan before the first solution)."""
    costs = [c for s, c in history if s <= t]
    return min(costs) if costs else float("nan")


def run_variants(robot: str, variants: dict[str, tuple[str, dict]], scenarios, seeds: int,
                 budget: float, first_seed: int = 0) -> dict[str, list[dict]]:
    """Plan every (scenario, seed) with every variant; one row per trial and variant."""
    from benchmarks.trials import interleaved

    out: dict[str, list[dict]] = defaultdict(list)
    for label, planner, sc, _k, seed, problem in interleaved(robot, variants, scenarios, seeds,
                                                                     first_seed):
        r = planner.plan(problem, budget, seed)
        history = [list(map(float, h)) for h in r.cost_history]
        if r.success and not history:  # a planner that stops at its first solution
            history = [[r.time_to_solution_s, r.path_duration_s]]
        out[label].append({"scenario": sc.name, "seed": seed, "success": r.success,
                           "tts": r.time_to_solution_s, "history": history,
                           "metric": r.cost_metric or "duration_s"})
        print(f"  {label:>12} {sc.name} seed {seed}: " + (
            f"first {history[0][1]:.2f} at {history[0][0]:.3f} s, best {history[-1][1]:.2f}"
            if history else "no solution"), flush=True)
    return out


def summarise(rows: list[dict], at: list[float], budget: float) -> list[str]:
    lines = []
    by_scenario: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_scenario[r["scenario"]].append(r)
    header = f"    {'scenario':<14} {'solved':>6} {'median tts':>10} {'first':>7} " + \
        " ".join(f"{'@' + format(t, 'g') + ' s':>8}" for t in at)
    lines.append(header)
    for name, rs in by_scenario.items():
        solved = [r for r in rs if r["history"]]
        tts = statistics.median([r["tts"] for r in solved]) if solved else float("nan")
        first = statistics.median([r["history"][0][1] for r in solved]) if solved else float("nan")
        cells = []
        for t in at:
            vals = [best_at(r["history"], t) for r in rs]
            vals = [v for v in vals if not math.isnan(v)]
            cells.append(f"{statistics.median(vals):8.2f}" if vals else f"{'-':>8}")
        lines.append(f"    {name:<14} {len(solved):>3}/{len(rs):<2} {tts:10.3f} {first:7.2f} "
                     + " ".join(cells))
    final = [best_at(r["history"], budget) for r in rows]
    ratios = [best_at(r["history"], budget) / r["history"][0][1] for r in rows if r["history"]]
    missing = sum(math.isnan(v) for v in final)
    lines.append(f"    sum of best cost at {budget:g} s: {sum(v for v in final if not math.isnan(v)):.2f}"
                 f" ({missing} trial(s) without a solution); median best/first: "
                 f"{statistics.median(ratios) if ratios else float('nan'):.2f}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="car", choices=robot_names())
    p.add_argument("--variant", action="append", default=[], required=True,
                   metavar="LABEL=PLANNER[,KEY=VALUE...]", help="a planner and settings (repeatable)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--first-seed", type=int, default=0,
                   help="the first seed index (seed indices first..first+seeds-1), so that two "
                        "processes can split the seeds of one comparison")
    p.add_argument("--budget", type=float, default=10.0)
    p.add_argument("--at", type=float, action="append", default=[],
                   help="report the best cost at these times too (default 1 s and the budget)")
    p.add_argument("--scenario-file", action="append", default=[],
                   help="more scenarios (validation maps only), e.g. a generated validation split")
    p.add_argument("--no-builtin", action="store_true", help="skip the robot's validation scenarios")
    args = p.parse_args(argv)
    if args.seeds < 1 or not args.budget > 0 or args.first_seed < 0:
        p.error("--seeds must be >= 1, --first-seed >= 0 and --budget > 0")

    import onnxruntime  # noqa: F401  (imported before torch could be)

    from benchmarks.profile_ditree import _variant
    from benchmarks.tune_baselines import _parse_value, tuning_scenarios

    try:
        scenarios = tuning_scenarios(args.robot, args.scenario_file, builtin=not args.no_builtin)
    except ValueError as exc:
        p.error(str(exc))
    try:
        variants = dict(_variant(v, _parse_value) for v in args.variant)
    except ValueError as exc:
        p.error(str(exc))
    at = sorted(set(args.at or [1.0]) | {args.budget})
    results = run_variants(args.robot, variants, scenarios, args.seeds, args.budget,
                           args.first_seed)
    print(f"\n{args.robot}, {len(scenarios)} scenarios x {args.seeds} seeds, budget {args.budget:g} s, "
          "one thread, variants interleaved trial by trial; medians over seeds")
    for label, rows in results.items():
        name, params = variants[label]
        print(f"\n=== {label}: {name} {params or '(defaults)'} (cost: {rows[0]['metric']})")
        print("\n".join(summarise(rows, at, args.budget)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
