"""``ditree-bench report DIR``: the paper's table, success against budget, path quality.

Reads ``DIR/results.csv`` (as a DataFrame, :func:`benchmarks.load_results`) and writes
``DIR/report.md``, ``DIR/report.html`` (figures embedded) and ``DIR/figures/*.png``. Statistics:

* success rate per (scenario, planner) with a 95 % Wilson score interval;
* mean +- sample std of the time to solution over the successful trials (as in the paper; a
  single value is shown without a spread);
* success at fixed budgets (1, 5, 10, 30, 60, 120 s) read off the recorded times to solution, and
  the empirical CDF of time to first solution as a curve (timeouts count as failures);
* median time to solution with failures as +inf, and a percentile bootstrap interval, on two
  clocks: planning after set-up (``time_to_solution_s``) and a cold start in a fresh process
  (``cold_time_to_solution_s``, where the results folder has it);
* path length, duration, clearance and control smoothness of the validated paths, and path length
  relative to a reference planner (RRT) on the scenarios both solved;
* for anytime planners (trials with a ``cost_history``), the best cost against time and a
  per-scenario table of first and best costs (:mod:`benchmarks.cost_report`).

The paper's published averages are set beside the table only for a run of its protocol (the 15
test scenarios at a 120 s budget), and the HTML page shows the per-trial plots (``--plots``) as
thumbnails.
"""

from __future__ import annotations

import base64
import html
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

import numpy as np

from ditree_envs.scenarios import TEST_ORDER, VALIDATION_ORDER

from .analysis import load_results
from .store import STATUSES, artefact_stem, read_sidecar

if TYPE_CHECKING:
    import pandas as pd

#: The paper's average success rate [%] over the 15 test scenarios at a 120 s budget
#: (FACTS / issue #4). Only averages are published; per-scenario values are not.
PAPER_SUCCESS_120S: dict[str, dict[str, float]] = {
    "car": {"ditree": 73.3, "dp": 46.0, "rrt": 45.0, "sst": 47.3},
    "ant": {"ditree": 35.7, "dp": 7.3, "rrt": 0.0, "sst": 0.0},
}
PAPER_ORDER = ("rrt", "sst", "dp", "ditree")
#: The paper's protocol: its 15 test scenarios, each trial at this budget [s].
PAPER_BUDGET_S = 120.0
#: The cold clock: a fresh process, every import and load counted (absent from older folders).
COLD_COLUMN = "cold_time_to_solution_s"
CLOCKS_NOTE = ("Time: planning after set-up (from the start of plan() to the first solution). "
               "Cold time: a fresh process, every import and load counted (import, policy load, set-up "
               "and plan).")
#: What each ``status`` in results.csv means (the legend of the report).
STATUS_MEANINGS = {
    "solved": "a solution within the budget that passed re-simulation (the only success)",
    "failed": "the planner spent its budget (or gave up) without a solution",
    "timeout": "hard-killed: the trial was still running at budget + grace, so the harness ended it",
    "late": "a valid solution, but found after the budget",
    "invalid": "the planner claimed a solution that failed re-simulation (collision or goal missed)",
    "crash": "the trial raised an error, its process died, or its set-up did not finish",
}
#: At most this many per-trial thumbnails per planner on the HTML page.
MAX_THUMBNAILS = 400
BUDGETS_S = (1.0, 5.0, 10.0, 30.0, 60.0, 120.0)
Z95 = 1.959963984540054


def robot_title(robot: str) -> str:
    """A robot's title in the report: its env id prefix from the registry ("CarMaze"), else its name."""
    from ditree_envs.robots import find_robot

    spec = find_robot(robot)
    return spec.env_prefix if spec is not None else robot
N_BOOTSTRAP = 2000


# --- statistics -------------------------------------------------------------------------------
def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval for a binomial proportion (as fractions; (0, 1) when n = 0)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def bootstrap_median(times: Sequence[float], n_boot: int = N_BOOTSTRAP, seed: int = 0,
                     level: float = 0.95) -> tuple[float, float, float]:
    """Median of times to solution (failures as +inf) and a percentile bootstrap interval."""
    t = np.asarray(times, dtype=float)
    if t.size == 0:
        return math.inf, math.inf, math.inf
    med = float(np.median(t))
    rng = np.random.default_rng(seed)
    boots = np.sort(np.median(t[rng.integers(0, t.size, size=(n_boot, t.size))], axis=1))
    alpha = (1.0 - level) / 2.0
    lo = float(boots[int(math.floor(alpha * (n_boot - 1)))])
    hi = float(boots[int(math.ceil((1.0 - alpha) * (n_boot - 1)))])
    return med, lo, hi


def _solved_mask(trials: pd.DataFrame) -> pd.Series:
    """Which trials succeeded, as plain bools (a missing ``success`` is a failure)."""
    return trials["success"].fillna(False).astype(bool)


def success_at(trials: pd.DataFrame, budget_s: float) -> float:
    """Fraction of trials solved within ``budget_s`` (by their recorded time to solution)."""
    if trials.empty:
        return float("nan")
    return int((_solved_mask(trials) & (trials["time_to_solution_s"] <= budget_s)).sum()) / len(trials)


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample std of the finite values (std nan for fewer than two: no spread to show)."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan")


def follows_paper_protocol(trials: pd.DataFrame) -> bool:
    """Whether trials (of one planner on one robot) ran the paper's protocol.

    That is every one of the 15 test scenarios, nothing else, and every trial at the 120 s budget:
    only then is an average over them comparable with the paper's published average.
    """
    limits = set(trials["time_limit_s"].tolist())
    return set(trials["scenario"]) == set(TEST_ORDER) and limits == {PAPER_BUDGET_S}


@dataclass
class Cell:
    """The trials of one planner on one scenario (or on all of them), as rows of the results frame."""

    planner: str
    scenario: str
    trials: pd.DataFrame

    @property
    def n(self) -> int:
        return len(self.trials)

    @property
    def solved(self) -> pd.DataFrame:
        return self.trials[_solved_mask(self.trials)]

    @property
    def k(self) -> int:
        return int(_solved_mask(self.trials).sum())

    @property
    def rate(self) -> float:
        return self.k / self.n if self.n else float("nan")

    def times(self) -> list[float]:
        return self.solved["time_to_solution_s"].tolist()

    def times_with_failures(self, column: str = "time_to_solution_s") -> list[float]:
        """One time per trial on the clock ``column``: failures +inf, solved trials without it left out."""
        return self.trials[column].where(_solved_mask(self.trials), math.inf).dropna().tolist()

    def metric(self, column: str) -> list[float]:
        values = self.solved[column]
        return values[np.isfinite(values)].tolist()

    def count(self, status: str) -> int:
        return int((self.trials["status"] == status).sum())


# --- formatting -------------------------------------------------------------------------------
def _time_digits(t: float) -> int:
    """Decimals for a time: two significant digits below 0.1 s (0.0049, not 0.00), else 2 or 1."""
    if 0 < abs(t) < 0.1:
        return 1 - math.floor(math.log10(abs(t)))
    return 2 if abs(t) < 10 else 1


def _fmt_t(t: float, digits: int | None = None) -> str:
    if not math.isfinite(t):
        return "–" if math.isnan(t) else "∞"
    return f"{t:.{_time_digits(t) if digits is None else digits}f}"


def _fmt_pct(p: float, digits: int = 0) -> str:
    return "–" if not math.isfinite(p) else f"{100 * p:.{digits}f}%"


def _fmt_ci(lo: float, hi: float, digits: int = 0) -> str:
    return f"({100 * lo:.{digits}f}–{100 * hi:.{digits}f})"


def _fmt_mean_std(m: float, s: float, unit: str = " s", digits: int | None = None) -> str:
    """``m ± s unit``; just ``m unit`` where there is no spread (a single value: ``s`` is nan)."""
    if not math.isfinite(m):
        return "–"
    digits = _time_digits(m) if digits is None else digits  # the spread to the mean's precision
    spread = f" ± {s:.{digits}f}" if math.isfinite(s) else ""
    return f"{m:.{digits}f}{spread}{unit}"


def _fmt_median(times: Sequence[float]) -> str:
    """Median (failures as +inf) with its bootstrap interval; no interval for a single trial."""
    if not times:
        return "–"
    med, lo, hi = bootstrap_median(times)
    if len(times) == 1 or math.isinf(lo):  # one trial, or too few solved for any finite bound
        return _fmt_t(med)
    return f"{_fmt_t(med)} [{_fmt_t(lo)}, {_fmt_t(hi)}]"


def _fmt_count(trials: pd.DataFrame, column: str) -> str:
    values = trials[column].dropna().astype(float).tolist()
    return f"{np.mean(values):.0f}" if values else "–"


def _cell_text(c: Cell) -> str:
    if c.n == 0:
        return "–"
    lo, hi = wilson_interval(c.k, c.n)
    m, s = _mean_std(c.times())
    time = f" · {_fmt_mean_std(m, s)}" if c.k else ""
    return f"{_fmt_pct(c.rate)} {_fmt_ci(lo, hi)}{time}"


def _html_cell(value: Any) -> str:
    text = html.escape(str(value))
    if text.startswith("**") and text.endswith("**") and len(text) > 4:
        return f"<b>{text[2:-2]}</b>"
    return text


class Table:
    """A table rendered to both Markdown and HTML."""

    def __init__(self, headers: Sequence[str], rows: Sequence[Sequence[str]], note: str = "",
                 text_columns: int = 1):
        self.headers = list(headers)
        self.rows = [list(r) for r in rows]
        self.note = note
        self.text_columns = text_columns  # the first columns hold words (left-aligned), the rest numbers

    def markdown(self) -> str:
        def line(cells):
            return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"
        align = ["---"] * self.text_columns + [":---:"] * (len(self.headers) - self.text_columns)
        out = [line(self.headers), "|" + "|".join(align) + "|"]
        out += [line(r) for r in self.rows]
        if self.note:
            out += ["", self.note]
        return "\n".join(out)

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in self.headers)
        body = "".join("<tr>" + "".join(
            f"<td class='text'>{_html_cell(c)}</td>" if i < self.text_columns else f"<td>{_html_cell(c)}</td>"
            for i, c in enumerate(r)) + "</tr>" for r in self.rows)
        note = f"<p class='note'>{html.escape(self.note)}</p>" if self.note else ""
        return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{note}"


@dataclass
class Section:
    title: str
    text: str = ""
    table: Table | None = None
    figure: str | None = None  # a file name under figures/
    terminal: bool = True      # also printed to the console
    level: int = 2
    warn: bool = False
    #: images shown as thumbnails that link to the full image: (path relative to the folder, caption)
    gallery: list[tuple[str, str]] = field(default_factory=list)


@dataclass
class Report:
    title: str
    sections: list[Section]
    figures: dict[str, bytes]

    def markdown(self, terminal: bool = False) -> str:
        out = [f"# {self.title}", ""]
        for s in self.sections:
            if terminal and not s.terminal:
                continue
            out += ["#" * s.level + " " + s.title, ""]
            if s.text:
                out += [s.text, ""]
            if s.table is not None:
                out += [s.table.markdown(), ""]
            if s.figure and not terminal:
                out += [f"![{s.title}](figures/{s.figure})", ""]
            if s.gallery and not terminal:
                out += [f"- [{caption}]({quote(href)})" for href, caption in s.gallery] + [""]
        return "\n".join(out).rstrip() + "\n"

    def html(self) -> str:
        css = ("body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;padding:0 1em;"
               "color:#222}"
               "table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:.9em}"
               "th,td{border:1px solid #ccc;padding:.3em .6em;text-align:center}"
               "th{background:#f2f2f2}td.text{text-align:left}"
               ".warn{background:#fde8e8;border-left:4px solid #c62828;padding:.5em 1em}"
               ".note{color:#555;font-size:.85em}img{max-width:100%}pre{white-space:pre-wrap}"
               ".thumbs{display:flex;flex-wrap:wrap;gap:.6em;margin:.5em 0 1.5em}"
               ".thumbs figure{margin:0;width:170px;font-size:.75em;color:#555;text-align:center}"
               ".thumbs img{width:170px;height:130px;object-fit:contain;border:1px solid #ccc;"
               "background:#fff}")
        parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}</title>"
                 f"<style>{css}</style></head><body><h1>{html.escape(self.title)}</h1>"]
        for s in self.sections:
            lvl = min(6, s.level)
            parts.append(f"<h{lvl}>{html.escape(s.title)}</h{lvl}>")
            if s.text:
                cls = " class='warn'" if s.warn else ""
                # listings keep their lines; a sentence reads as prose
                body = (f"<pre>{html.escape(s.text)}</pre>" if "\n" in s.text or s.warn
                        else f"<p>{html.escape(s.text)}</p>")
                parts.append(f"<div{cls}>{body}</div>")
            if s.table is not None:
                parts.append(s.table.html())
            if s.figure and s.figure in self.figures:
                data = base64.b64encode(self.figures[s.figure]).decode()
                parts.append(f"<img alt='{html.escape(s.title)}' src='data:image/png;base64,{data}'>")
            if s.gallery:
                thumbs = "".join(
                    f"<figure><a href='{html.escape(quote(href))}'><img loading='lazy' "
                    f"src='{html.escape(quote(href))}' alt='{html.escape(caption)}'></a>"
                    f"<figcaption>{html.escape(caption)}</figcaption></figure>"
                    for href, caption in s.gallery)
                parts.append(f"<div class='thumbs'>{thumbs}</div>")
        parts.append("</body></html>")
        return "\n".join(parts)


# --- building the report ----------------------------------------------------------------------
def _ordered(values: Sequence[str], preferred: Sequence[str] = ()) -> list[str]:
    seen = list(dict.fromkeys(values))
    first = [v for v in preferred if v in seen]
    return first + [v for v in seen if v not in first]


def _robot_sections(robot: str, trials: pd.DataFrame, reference: str, figures: dict[str, bytes],
                    plots_dir: Path | None, planner_order: Sequence[str] = ()) -> list[Section]:
    title = robot_title(robot)
    planners = _ordered(trials["planner"].tolist(), planner_order)
    scenarios = _ordered(trials["scenario"].tolist(), TEST_ORDER + VALIDATION_ORDER)
    empty = trials.iloc[:0]
    by_cell = dict(iter(trials.groupby(["planner", "scenario"], sort=False)))
    cells = {(p, s): Cell(p, s, by_cell.get((p, s), empty)) for p in planners for s in scenarios}
    overall = {p: Cell(p, "all", t) for p, t in trials.groupby("planner", sort=False)}
    limits = sorted(set(trials["time_limit_s"].dropna().tolist()) - {math.inf, -math.inf})
    limit = limits[-1] if limits else 120.0
    counts = sorted({c.n for c in cells.values() if c.n})
    sections: list[Section] = []

    # loud problems first
    invalid = trials[~trials["valid"].fillna(True).astype(bool)].to_dict("records")
    if invalid:
        lines = [f"{len(invalid)} solution(s) claimed by a planner FAILED re-simulation and count as "
                 f"failures:"]
        lines += [f"  {r['planner']} on {r['scenario']} trial {r['trial']}: {r['validation']}"
                  for r in invalid[:50]]
        if len(invalid) > 50:
            lines.append(f"  ... and {len(invalid) - 50} more (status 'invalid' in results.csv)")
        sections.append(Section(f"{title}: INVALID SOLUTIONS", "\n".join(lines), warn=True))
    crashes = trials[trials["status"] == "crash"].to_dict("records")
    if crashes:
        lines = [f"{len(crashes)} trial(s) crashed (counted as failures):"]
        lines += [f"  {r['planner']} on {r['scenario']} trial {r['trial']}: {r['error']}"
                  for r in crashes[:20]]
        if len(crashes) > 20:
            lines.append(f"  ... and {len(crashes) - 20} more")
        sections.append(Section(f"{title}: crashed trials", "\n".join(lines), warn=True))

    # the paper's table; its averages only beside planners that ran its protocol
    published = PAPER_SUCCESS_120S.get(robot, {})
    paper = {p: published[p] for p in planners
             if p in published and follows_paper_protocol(overall[p].trials)}
    body = [[s] + [_cell_text(cells[(p, s)]) for p in planners] for s in scenarios]
    avg = ["**Average**"]
    for p in planners:
        per = [cells[(p, s)].rate for s in scenarios if cells[(p, s)].n]
        c = overall[p]
        lo, hi = wilson_interval(c.k, c.n)
        m, sd = _mean_std(c.times())
        avg.append(f"{100 * float(np.mean(per)):.1f}% {_fmt_ci(lo, hi)}"
                   + (f" · {_fmt_mean_std(m, sd)}" if c.k else ""))
    body.append(avg)
    show_paper = bool(paper)
    if show_paper:
        body.append(["Paper (average, 120 s)"]
                    + [f"{paper[p]:.1f}%" if p in paper else "–" for p in planners])
    note = (f"Success rate (95 % Wilson interval) · mean ± std time to solution over the successful trials. "
            f"{'/'.join(map(str, counts)) or 0} trial(s) per cell, time limit "
            f"{'/'.join(f'{x:g}' for x in limits)} s. Average: mean of the per-scenario success rates "
            f"(interval and time pooled over all trials).")
    if show_paper:
        note += " Paper: the published averages over its 15 test scenarios at 120 s (no per-scenario values)."
    elif any(p in published for p in planners):
        note += (" The paper's published averages are shown only for a run of its protocol (the 15 test "
                 "scenarios at 120 s); this one is not.")
    sections.append(Section(f"{title}: success rate and time to solution",
                            table=Table(["Scenario"] + planners, body, note)))

    # per planner summary with medians on both clocks
    has_cold = bool(np.isfinite(trials[COLD_COLUMN]).any())
    body = []
    for p in planners:
        c = overall[p]
        lo, hi = wilson_interval(c.k, c.n)
        m, sd = _mean_std(c.times())
        cold = _fmt_median(c.times_with_failures(COLD_COLUMN)) if has_cold else "—"
        line = [p, c.n, c.k, f"{_fmt_pct(c.rate, 1)} {_fmt_ci(lo, hi, 1)}", _fmt_mean_std(m, sd),
                _fmt_median(c.times_with_failures()), cold]
        if show_paper:
            line.append(f"{paper[p]:.1f}%" if p in paper else "–")
        body.append(line)
    sections.append(Section(f"{title}: per planner", table=Table(
        ["Planner", "Trials", "Solved", "Success (95 % CI)", "Time mean ± std", "Median time [95 % CI]",
         "Median cold time [95 % CI]"] + (["Paper (120 s)"] if show_paper else []), body,
        CLOCKS_NOTE + (" (Not recorded in this results folder, which predates the cold clock.)"
                       if not has_cold else "")
        + " Medians count failures as +∞ (∞ unless more than half the trials succeed); "
        f"their interval is a {N_BOOTSTRAP}-sample percentile bootstrap over trials.")))

    # what became of the trials, with the legend of the statuses
    statuses = list(STATUSES) + sorted(set(trials["status"]) - set(STATUSES))
    body = [[s_, STATUS_MEANINGS.get(s_, "–")] + [overall[p].count(s_) for p in planners]
            for s_ in statuses]
    sections.append(Section(f"{title}: trial outcomes", table=Table(
        ["Status", "Meaning"] + planners, body,
        "Trials per status. Every status but 'solved' counts as a failure.", text_columns=2)))

    # success against budget
    budgets = [b for b in BUDGETS_S if b <= limit + 1e-9]
    if not budgets or budgets[-1] < limit - 1e-9:
        budgets.append(limit)
    body = [[p] + [_fmt_pct(success_at(overall[p].trials, b), 1) for b in budgets] for p in planners]
    sections.append(Section(f"{title}: success rate at a given budget", table=Table(
        ["Planner"] + [f"{b:g} s" for b in budgets], body,
        "Read off each trial's time to first solution in the one run (a trial solved after t counts "
        "as a failure at budget t).")))
    fig = f"success_vs_time_{robot}.png"
    from .plots import success_curve_png
    curves = [(p, np.sort(overall[p].times()), overall[p].n) for p in planners]
    figures[fig] = success_curve_png(curves, limit, f"{title}: success rate vs planning time",
                                     paper or None)
    sections.append(Section(f"{title}: success rate vs time", figure=fig,
                            text="Empirical CDF of the time to first solution (planning time, after "
                                 "set-up) over all trials of each planner; log time axis from just "
                                 "before the first solution to the budget; failures never reach the "
                                 "curve.", terminal=False))

    # cost over time, for planners whose trials record a cost_history (anytime planners)
    from .cost_report import cost_sections
    sections += cost_sections(title, robot, trials, planners, scenarios, figures)

    # path quality
    body = []
    for p in planners:
        c = overall[p]
        if not c.k:
            body.append([p, 0, "–", "–", "–", "–", "–"])
            continue
        clear = c.metric("min_clearance_m")
        body.append([p, c.k, _fmt_mean_std(*_mean_std(c.metric("path_length_m")), " m", 2),
                     _fmt_mean_std(*_mean_std(c.metric("path_duration_s")), " s", 2),
                     _fmt_mean_std(*_mean_std(clear), " m", 3), f"{min(clear):.3f} m" if clear else "–",
                     _fmt_mean_std(*_mean_std(c.metric("smoothness")), "")])
    sections.append(Section(f"{title}: path quality (validated solutions)", table=Table(
        ["Planner", "Paths", "Length", "Duration", "Min clearance", "Worst clearance", "Smoothness"], body,
        "Over the re-simulated paths of the successful trials. Length: planar distance travelled; "
        "duration: steps × dt; clearance: the footprint's smallest distance to a wall along the path; "
        "smoothness: mean squared change of the action between steps (0 = constant controls).")))

    # length relative to the reference planner
    others = [p for p in planners if p != reference]
    if reference in planners and others:
        body, ratios = [], defaultdict(list)
        for s in scenarios:
            ref = cells[(reference, s)].metric("path_length_m")
            line = [s]
            for p in others:
                mine = cells[(p, s)].metric("path_length_m")
                if ref and mine:
                    q = float(np.mean(mine) / np.mean(ref))
                    ratios[p].append(q)
                    line.append(f"{q:.2f}")
                else:
                    line.append("–")
            body.append(line)
        body.append(["**Geometric mean**"] + [
            f"{math.exp(np.mean(np.log(ratios[p]))):.2f} ({len(ratios[p])} sc.)" if ratios[p] else "–"
            for p in others])
        sections.append(Section(f"{title}: path length relative to {reference}", table=Table(
            ["Scenario"] + others, body,
            f"Mean path length of the planner's solutions / mean path length of {reference}'s, on the "
            f"scenarios where both solved at least one trial (< 1: shorter than {reference}).")))
    elif others:
        sections.append(Section(f"{title}: path length relative to {reference}",
                                text=f"No {reference} results in this folder: relative length omitted "
                                     f"(choose another with --reference)."))

    # details per scenario and planner (files only)
    body = []
    for s in scenarios:
        for p in planners:
            c = cells[(p, s)]
            if not c.n:
                continue
            lo, hi = wilson_interval(c.k, c.n)
            med, mlo, mhi = bootstrap_median(c.times_with_failures())
            body.append([s, p, c.n, f"{_fmt_pct(c.rate)} {_fmt_ci(lo, hi)}",
                         _fmt_mean_std(*_mean_std(c.times())),
                         f"{_fmt_t(med)} [{_fmt_t(mlo)}, {_fmt_t(mhi)}]",
                         _fmt_mean_std(*_mean_std(c.metric("path_length_m")), " m", 2),
                         _fmt_mean_std(*_mean_std(c.metric("path_duration_s")), " s", 2),
                         _fmt_mean_std(*_mean_std(c.metric("min_clearance_m")), " m", 3),
                         _fmt_mean_std(*_mean_std(c.metric("smoothness")), ""),
                         _fmt_count(c.trials, "iterations"), _fmt_count(c.trials, "tree_size")])
    sections.append(Section(f"{title}: details per scenario and planner", table=Table(
        ["Scenario", "Planner", "Trials", "Success", "Time", "Median [95 % CI]", "Length", "Duration",
         "Min clearance", "Smoothness", "Iterations", "Tree size"], body), terminal=False))

    sections += _plot_sections(title, trials.assign(success=_solved_mask(trials)).to_dict("records"),
                               planners, scenarios, plots_dir)
    return sections


def _plot_sections(title: str, rows: list[dict], planners: Sequence[str], scenarios: Sequence[str],
                   plots_dir: Path | None) -> list[Section]:
    """The per-trial PNGs (``plots/<planner>/<scenario>_NNN.png``) of these rows, as thumbnails."""
    if plots_dir is None or not plots_dir.is_dir():
        return []
    by_planner: dict[str, list[tuple[str, str]]] = defaultdict(list)
    rank = {s: i for i, s in enumerate(scenarios)}
    for r in sorted(rows, key=lambda r: (rank[r["scenario"]], r["trial"])):
        rel = f"{artefact_stem(r['planner'], r['scenario'], r['trial'])}.png"
        if not (plots_dir / rel).is_file():
            continue
        when = f" {_fmt_t(r['time_to_solution_s'])} s" if r["success"] else ""
        by_planner[r["planner"]].append((f"{plots_dir.name}/{rel}",
                                         f"{r['scenario']} #{r['trial']}: {r['status']}{when}"))
    if not by_planner:
        return []
    total = sum(map(len, by_planner.values()))
    out = [Section(f"{title}: per-trial plots", terminal=False,
                   text=f"{total} PNG(s) of each trial's tree and path, under {plots_dir.name}/ "
                        f"(click a thumbnail for the full image).")]
    for p in planners:
        shown = by_planner.get(p, [])
        if not shown:
            continue
        text = (f"The first {MAX_THUMBNAILS} of {len(shown)}; the rest are in {plots_dir.name}/{p}/."
                if len(shown) > MAX_THUMBNAILS else "")
        out.append(Section(f"{p} ({len(shown)})", text=text, gallery=shown[:MAX_THUMBNAILS], level=3,
                           terminal=False))
    return out


def _run_info(out_dir: Path) -> Section | None:
    side = read_sidecar(out_dir)
    if not side.get("runs"):
        return None
    last = side["runs"][-1]
    m = last.get("machine", {})
    pk = {k: v for k, v in (m.get("packages") or {}).items() if v}
    text = (f"{len(side['runs'])} invocation(s); last: {last.get('command_line', '')}\n"
            f"machine: {m.get('hostname')} · {m.get('cpu')} · {m.get('cpu_count')} CPUs · "
            f"{m.get('memory_gb')} GiB · Python {m.get('python')}\n"
            f"git: {m.get('git_commit')}{' (dirty)' if m.get('git_dirty') else ''}\n"
            f"packages: " + ", ".join(f"{k} {v}" for k, v in pk.items()))
    return Section("Run", text, terminal=False)


def build_report(out_dir: str | Path, reference: str = "rrt") -> Report:
    """Statistics, tables and figures for a results folder (nothing is written)."""
    out_dir = Path(out_dir)
    trials = load_results(out_dir)
    if trials.empty:
        raise ValueError(f"{out_dir / 'results.csv'} has no finished trials yet")
    figures: dict[str, bytes] = {}
    sections: list[Section] = []
    from ditree_envs.robots import robot_names

    robots = _ordered(trials["robot"].tolist(), robot_names())
    # planners in the order the runs named them, then the paper's order, then as they appear
    order = [p for run in read_sidecar(out_dir).get("runs", [])
             for p in (run.get("config") or {}).get("planners", [])]
    order = list(dict.fromkeys(order + list(PAPER_ORDER)))
    for robot in robots:
        sections += _robot_sections(robot, trials[trials["robot"] == robot], reference, figures,
                                    out_dir / "plots", order)
    from .tracking import tracking_sections
    sections += tracking_sections(out_dir)
    info = _run_info(out_dir)
    if info is not None:
        sections.append(info)
    return Report(f"ditree-bench report: {out_dir.name}", sections, figures)


def write_report(out_dir: str | Path, reference: str = "rrt", html_page: bool = True,
                 echo: bool = True) -> dict[str, Path]:
    """Write ``report.md``, ``report.html`` and ``figures/`` into the results folder."""
    out_dir = Path(out_dir)
    report = build_report(out_dir, reference)
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
    paths: dict[str, Path] = {}
    for name, data in report.figures.items():
        (fig_dir / name).write_bytes(data)
        paths[name] = fig_dir / name
    md = out_dir / "report.md"
    md.write_text(report.markdown())
    paths["markdown"] = md
    if html_page:
        page = out_dir / "report.html"
        page.write_text(report.html())
        paths["html"] = page
    if echo:
        print(report.markdown(terminal=True))
        print(f"report: {md}" + (f", {paths['html']}" if html_page else "") + f"; figures in {fig_dir}/")
    return paths
