"""Paired comparison of the planners of one ditree-bench run (same scenarios and seeds), as
used for docs/procedural.md, *Item 5*:

    python docs/results/car-generated-2026-12-18/compare.py RESULTS_CSV [--reference ditree] [--by family]

Per group (all, or per map family): solved / trials, median planning time (failures +inf),
paired time ratio (geometric mean over the trials both solved, planner / reference), median
iterations, mean path length and the length ratio (geometric mean over the scenarios both
solved of mean length / the reference's mean length).
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
from collections import defaultdict


def family(scenario: str) -> str:
    """maze-s1001-0000 -> maze; ood-car-200.rooms-0001 -> rooms; ValSmall -> ValSmall."""
    name = scenario.split(".", 1)[1] if scenario.startswith("ood-") else scenario
    if "-" in name:
        return name.split("-", 1)[0]
    return name


def median_inf(values: list[float]) -> float:
    return statistics.median(values) if values else math.inf


def gmean(values: list[float]) -> float:
    return math.exp(sum(math.log(v) for v in values) / len(values)) if values else math.nan


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("csv")
    ap.add_argument("--reference", default="ditree")
    ap.add_argument("--by", choices=("all", "family"), default="all")
    args = ap.parse_args()
    with open(args.csv, newline="") as f:
        rows = list(csv.DictReader(f))
    planners = list(dict.fromkeys(r["planner"] for r in rows))
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        groups["all"].append(r)
        if args.by == "family":
            groups[family(r["scenario"])].append(r)
    ref = args.reference
    print("| group | planner | solved | median time [s] | time ratio (paired) | median iterations "
          "| mean length [m] | length ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for g, rs in groups.items():
        trial = {(r["planner"], r["scenario"], r["trial"]): r for r in rs}
        for p in planners:
            mine = [r for r in rs if r["planner"] == p]
            ok = [r for r in mine if r["status"] == "solved"]
            times = [float(r["time_to_solution_s"]) if r["status"] == "solved" else math.inf for r in mine]
            its = [float(r["iterations"]) for r in ok if r["iterations"]]
            ratios, lens = [], defaultdict(list)
            for r in ok:
                other = trial.get((ref, r["scenario"], r["trial"]))
                if other is not None and other["status"] == "solved":
                    ratios.append(float(r["time_to_solution_s"]) / float(other["time_to_solution_s"]))
                lens[r["scenario"]].append(float(r["path_length_m"]))
            ref_lens = defaultdict(list)
            for r in rs:
                if r["planner"] == ref and r["status"] == "solved":
                    ref_lens[r["scenario"]].append(float(r["path_length_m"]))
            lratios = [statistics.mean(v) / statistics.mean(ref_lens[s])
                       for s, v in lens.items() if s in ref_lens]
            all_len = [float(r["path_length_m"]) for r in ok]
            print(f"| {g} | {p} | {len(ok)}/{len(mine)} | {median_inf(times):.2f} | "
                  f"{gmean(ratios):.2f} ({len(ratios)}) | {median_inf(its):.0f} | "
                  f"{statistics.mean(all_len) if all_len else math.nan:.1f} | "
                  f"{gmean(lratios):.2f} ({len(lratios)} sc.) |")


if __name__ == "__main__":
    main()
