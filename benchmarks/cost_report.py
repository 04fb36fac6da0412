"""The report's cost-over-time sections, for planners whose trials record a ``cost_history``.

Per robot and per cost metric (one figure each: a duration and a length do not share an axis):

* **best cost vs time** (like Planner Arena's best-cost plot): each solved trial's best cost as a
  step function of time, from its first solution on, divided by its scenario's median
  first-solution cost over every anytime planner's trials (so that scenarios of different size
  pool); per planner the median over the trials that have a solution by then, a 25-75 % band,
  and below it the share of the planner's trials that have one;
* **per scenario**: per planner the median first-solution cost, the median best cost at 10 s and
  at the budget (each trial's ``time_limit_s``), and the median of the per-trial ratios
  best / first at both times.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .cost_history import METRIC_UNITS, best_at, metric_label
from .report import Section, Table

if TYPE_CHECKING:
    import pandas as pd

#: The early time at which the table reads the best cost (as in issue 18's targets) [s].
EARLY_S = 10.0
#: Points of the figure's (log-spaced) time grid.
GRID_POINTS = 240


@dataclass
class Run:
    """One solved trial with a history."""

    scenario: str
    history: list[list[float]]
    limit_s: float

    @property
    def first_t(self) -> float:
        return self.history[0][0]

    @property
    def first(self) -> float:
        return self.history[0][1]

    def best(self, t: float) -> float:
        """Best cost at ``t``, read no later than the trial's budget (nan before its first solution)."""
        return best_at(self.history, min(t, self.limit_s))


@dataclass
class Curve:
    """What the figure draws for one planner: on ``t``, the median and quartiles of the normalised
    best cost over the trials solved by then (nan where none is), and how many are."""

    planner: str
    t: np.ndarray
    median: np.ndarray
    q25: np.ndarray
    q75: np.ndarray
    solved: np.ndarray
    n: int


def _runs(trials: pd.DataFrame, metric: str) -> dict[str, list[Run]]:
    """Per planner, its solved trials with a history in ``metric``."""
    out: dict[str, list[Run]] = {}
    for r in trials.to_dict("records"):
        if r["status"] == "solved" and r["cost_metric"] == metric and r["cost_history"]:
            limit = r["time_limit_s"] if math.isfinite(r["time_limit_s"]) else math.inf
            out.setdefault(r["planner"], []).append(Run(r["scenario"], r["cost_history"], limit))
    return out


def _median(values: Sequence[float]) -> float:
    v = [x for x in values if math.isfinite(x)]
    return float(np.median(v)) if v else float("nan")


def _fmt(x: float) -> str:
    """A cost or a ratio, to two decimals (a cost of 1000 or more to one)."""
    return "–" if not math.isfinite(x) else f"{x:.{2 if abs(x) < 1000 else 1}f}"


def curves(runs: dict[str, list[Run]], totals: dict[str, int], planners: Sequence[str],
           t_max: float) -> tuple[list[Curve], bool]:
    """The figure's curves and whether they are normalised (more than one scenario)."""
    firsts: dict[str, list[float]] = {}
    for rs in runs.values():
        for r in rs:
            firsts.setdefault(r.scenario, []).append(r.first)
    normalise = len(firsts) > 1
    ref = {s: (float(np.median(v)) if normalise else 1.0) for s, v in firsts.items()}
    t0 = min(r.first_t for rs in runs.values() for r in rs)
    t_min = max(min(0.8 * t0, 0.5 * t_max), 1e-3)
    grid = np.geomspace(t_min, t_max, GRID_POINTS)
    out = []
    for p in planners:
        rs = runs.get(p, [])
        if not rs:
            continue
        values = np.array([[r.best(t) / ref[r.scenario] if ref[r.scenario] > 0 else math.nan for t in grid]
                           for r in rs])
        solved = np.isfinite(values).sum(axis=0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-nan columns: before any solution
            q25, med, q75 = np.nanpercentile(values, [25, 50, 75], axis=0)
        out.append(Curve(p, grid, med, q25, q75, solved, totals.get(p, len(rs))))
    return out, normalise


def _table(runs: dict[str, list[Run]], totals_by: dict[tuple[str, str], int], planners: Sequence[str],
           scenarios: Sequence[str], early: bool) -> list[list[str]]:
    body = []
    for s in scenarios:
        cells = {p: [r for r in runs.get(p, []) if r.scenario == s] for p in planners}
        at_budget = {p: _median([r.best(math.inf) for r in rs]) for p, rs in cells.items()}
        lowest = min((v for v in at_budget.values() if math.isfinite(v)), default=math.nan)
        for p, rs in cells.items():
            n = totals_by.get((p, s), 0)
            if not n:
                continue
            best = _fmt(at_budget[p])
            if sum(math.isfinite(v) for v in at_budget.values()) > 1 and at_budget[p] == lowest:
                best = f"**{best}**"
            line = [s, p, f"{len(rs)}/{n}", _fmt(_median([r.first for r in rs]))]
            if early:
                line.append(_fmt(_median([r.best(EARLY_S) for r in rs])))
            line.append(best)
            if early:
                line.append(_fmt(_median([r.best(EARLY_S) / r.first for r in rs if r.first > 0])))
            line.append(_fmt(_median([r.best(math.inf) / r.first for r in rs if r.first > 0])))
            body.append(line)
    for p in planners:  # the ratios pooled over the scenarios
        rs = runs.get(p, [])
        n = sum(v for (q, _), v in totals_by.items() if q == p)
        if not rs or len(scenarios) < 2:
            continue
        line = ["**All scenarios**", p, f"{len(rs)}/{n}", "–"] + (["–"] if early else []) + ["–"]
        if early:
            line.append(_fmt(_median([r.best(EARLY_S) / r.first for r in rs if r.first > 0])))
        line.append(_fmt(_median([r.best(math.inf) / r.first for r in rs if r.first > 0])))
        body.append(line)
    return body


def cost_sections(title: str, robot: str, trials: pd.DataFrame, planners: Sequence[str],
                  scenarios: Sequence[str], figures: dict[str, bytes]) -> list[Section]:
    """The cost-over-time figure and table of one robot, one pair per cost metric (none when no
    trial has a history)."""
    metrics = [m for m in list(METRIC_UNITS) + sorted(set(trials["cost_metric"]) - set(METRIC_UNITS)) if m]
    sections: list[Section] = []
    for metric in metrics:
        runs = _runs(trials, metric)
        if not runs:
            continue
        mine = [p for p in planners if p in runs]
        sub = trials[trials["planner"].isin(mine)]
        totals = sub.groupby("planner").size().to_dict()
        totals_by = sub.groupby(["planner", "scenario"]).size().to_dict()
        limits = sorted({r.limit_s for rs in runs.values() for r in rs if math.isfinite(r.limit_s)})
        t_max = limits[-1] if limits else max(r.history[-1][0] for rs in runs.values() for r in rs)
        what, unit = METRIC_UNITS.get(metric, (metric, ""))
        label = metric_label(metric)
        tag = f"{robot}_{metric}"
        fig = f"cost_vs_time_{tag}.png"
        cs, normalised = curves(runs, totals, mine, t_max)
        from .plots import cost_curve_png
        ylabel = (f"best {what} / scenario's median first" + (f" [{unit}/{unit}]" if unit else "")
                  if normalised else f"best {label}")
        figures[fig] = cost_curve_png(cs, t_max, ylabel, f"{title}: best {what} vs planning time")
        pooled = (f"divided by its scenario's median first-solution {what} over all these planners' trials "
                  f"(so that {len({r.scenario for rs in runs.values() for r in rs})} scenarios pool; 1 = a "
                  f"typical first solution)" if normalised else f"in {unit or 'its unit'}")
        sections.append(Section(
            f"{title}: best {what} vs time", figure=fig, terminal=False,
            text=(f"Each solved trial's best {what} as a step function of planning time from its first "
                  f"solution, {pooled}; the line is the median over the trials that have a solution by "
                  f"then, the band their 25–75 % range. A trial enters at its first solution, so the "
                  f"median can rise when costly late first solutions join. Below: the share of each "
                  f"planner's trials that have a solution (with a history) by then; the legend gives "
                  f"solved / trials. Log time axis up to the budget.")))
        early = bool(limits) and EARLY_S < limits[-1]
        headers = (["Scenario", "Planner", "Solved", f"First [{unit}]" if unit else "First"]
                   + ([f"Best @ {EARLY_S:g} s"] if early else []) + ["Best @ budget"]
                   + ([f"Best/first @ {EARLY_S:g} s"] if early else []) + ["Best/first @ budget"])
        note = (f"Cost: {label} ({metric}) of the best path so far, from each planner's cost_history, over "
                f"its solved trials. Medians over trials: First = first solution; Best @ t = best cost "
                f"at t (over the trials solved by then); budget = each trial's time_limit_s "
                f"({'/'.join(f'{x:g}' for x in limits)} s); Best/first = the median of the per-trial "
                f"ratios (< 1: the planner improved on its own first path). Bold: the lowest best cost "
                f"at the budget on the scenario. Solved: trials with a history / trials.")
        sections.append(Section(f"{title}: {what} over time per scenario", table=Table(
            headers, _table(runs, totals_by, mine, scenarios, early), note, text_columns=2)))
    return sections
