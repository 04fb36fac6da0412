"""``ditree-bench report DIR``: the paper's table, success against budget, path quality.

Reads ``DIR/results.csv`` and writes ``DIR/report.md``, ``DIR/report.html`` (figures embedded)
and ``DIR/figures/*.png``. Statistics:

* success rate per (scenario, planner) with a 95 % Wilson score interval;
* mean +- sample std of the time to solution over the successful trials (as in the paper);
* success at fixed budgets (1, 5, 10, 30, 60, 120 s) read off the recorded times to solution, and
  the empirical CDF of time to first solution as a curve (timeouts count as failures);
* median time to solution with failures as +inf, and a percentile bootstrap interval;
* path length, duration, clearance and control smoothness of the validated paths, and path length
  relative to a reference planner (RRT) on the scenarios both solved.
"""

from __future__ import annotations

import base64
import html
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ditree_envs.scenarios import TEST_ORDER, VALIDATION_ORDER

from .store import read_results, read_sidecar

#: The paper's average success rate [%] over the 15 test scenarios at a 120 s budget
#: (FACTS / issue #4). Only averages are published; per-scenario values are not.
PAPER_SUCCESS_120S: dict[str, dict[str, float]] = {
    "car": {"ditree": 73.3, "dp": 46.0, "rrt": 45.0, "sst": 47.3},
    "ant": {"ditree": 35.7, "dp": 7.3, "rrt": 0.0, "sst": 0.0},
}
PAPER_ORDER = ("rrt", "sst", "dp", "ditree")
BUDGETS_S = (1.0, 5.0, 10.0, 30.0, 60.0, 120.0)
ROBOT_TITLES = {"car": "CarMaze", "ant": "AntMaze"}
Z95 = 1.959963984540054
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


def success_at(rows: Sequence[dict], budget_s: float) -> float:
    """Fraction of trials solved within ``budget_s`` (by their recorded time to solution)."""
    if not rows:
        return float("nan")
    return sum(1 for r in rows if r["success"] and _num(r["time_to_solution_s"]) <= budget_s) / len(rows)


def _num(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return f


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


@dataclass
class Cell:
    """The trials of one planner on one scenario (or on all of them)."""

    planner: str
    scenario: str
    rows: list[dict] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.rows)

    @property
    def solved(self) -> list[dict]:
        return [r for r in self.rows if r["success"]]

    @property
    def k(self) -> int:
        return len(self.solved)

    @property
    def rate(self) -> float:
        return self.k / self.n if self.n else float("nan")

    def times(self) -> list[float]:
        return [_num(r["time_to_solution_s"]) for r in self.solved]

    def times_with_failures(self) -> list[float]:
        return [_num(r["time_to_solution_s"]) if r["success"] else math.inf for r in self.rows]

    def metric(self, column: str) -> list[float]:
        return [_num(r[column]) for r in self.solved if math.isfinite(_num(r.get(column)))]

    def count(self, status: str) -> int:
        return sum(1 for r in self.rows if r["status"] == status)


# --- formatting -------------------------------------------------------------------------------
def _fmt_t(t: float) -> str:
    if not math.isfinite(t):
        return "–" if math.isnan(t) else "∞"
    return f"{t:.2f}" if t < 10 else f"{t:.1f}"


def _fmt_pct(p: float, digits: int = 0) -> str:
    return "–" if not math.isfinite(p) else f"{100 * p:.{digits}f}%"


def _fmt_ci(lo: float, hi: float, digits: int = 0) -> str:
    return f"({100 * lo:.{digits}f}–{100 * hi:.{digits}f})"


def _fmt_mean_std(m: float, s: float, unit: str = " s", digits: int | None = None) -> str:
    if not math.isfinite(m):
        return "–"
    if digits is None:
        return f"{_fmt_t(m)} ± {_fmt_t(s)}{unit}"
    return f"{m:.{digits}f} ± {s:.{digits}f}{unit}"


def _fmt_count(rows: Sequence[dict], column: str) -> str:
    values = [_num(r[column]) for r in rows if r.get(column) is not None]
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

    def __init__(self, headers: Sequence[str], rows: Sequence[Sequence[str]], note: str = ""):
        self.headers = list(headers)
        self.rows = [list(r) for r in rows]
        self.note = note

    def markdown(self) -> str:
        def line(cells):
            return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"
        out = [line(self.headers), "|" + "|".join(["---"] + [":---:"] * (len(self.headers) - 1)) + "|"]
        out += [line(r) for r in self.rows]
        if self.note:
            out += ["", self.note]
        return "\n".join(out)

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in self.headers)
        body = "".join("<tr>" + "".join(f"<td>{_html_cell(c)}</td>" for c in r) + "</tr>"
                       for r in self.rows)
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
        return "\n".join(out).rstrip() + "\n"

    def html(self) -> str:
        css = ("body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;padding:0 1em;"
               "color:#222}"
               "table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:.9em}"
               "th,td{border:1px solid #ccc;padding:.3em .6em;text-align:center}"
               "th{background:#f2f2f2}td:first-child{text-align:left}"
               ".warn{background:#fde8e8;border-left:4px solid #c62828;padding:.5em 1em}"
               ".note{color:#555;font-size:.85em}img{max-width:100%}pre{white-space:pre-wrap}")
        parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}</title>"
                 f"<style>{css}</style></head><body><h1>{html.escape(self.title)}</h1>"]
        for s in self.sections:
            lvl = min(6, s.level)
            parts.append(f"<h{lvl}>{html.escape(s.title)}</h{lvl}>")
            if s.text:
                cls = " class='warn'" if s.warn else ""
                parts.append(f"<div{cls}><pre>{html.escape(s.text)}</pre></div>")
            if s.table is not None:
                parts.append(s.table.html())
            if s.figure and s.figure in self.figures:
                data = base64.b64encode(self.figures[s.figure]).decode()
                parts.append(f"<img alt='{html.escape(s.title)}' src='data:image/png;base64,{data}'>")
        parts.append("</body></html>")
        return "\n".join(parts)


# --- building the report ----------------------------------------------------------------------
def _ordered(values: Sequence[str], preferred: Sequence[str] = ()) -> list[str]:
    seen = list(dict.fromkeys(values))
    first = [v for v in preferred if v in seen]
    return first + [v for v in seen if v not in first]


def _robot_sections(robot: str, rows: list[dict], reference: str, figures: dict[str, bytes],
                    plots_dir: Path | None, planner_order: Sequence[str] = ()) -> list[Section]:
    title = ROBOT_TITLES.get(robot, robot)
    planners = _ordered([r["planner"] for r in rows], planner_order)
    scenarios = _ordered([r["scenario"] for r in rows], TEST_ORDER + VALIDATION_ORDER)
    cells = {(p, s): Cell(p, s) for p in planners for s in scenarios}
    overall = {p: Cell(p, "all") for p in planners}
    for r in rows:
        cells[(r["planner"], r["scenario"])].rows.append(r)
        overall[r["planner"]].rows.append(r)
    limits = sorted({_num(r["time_limit_s"]) for r in rows if math.isfinite(_num(r["time_limit_s"]))})
    limit = limits[-1] if limits else 120.0
    trials = sorted({c.n for c in cells.values() if c.n})
    sections: list[Section] = []

    # loud problems first
    invalid = [r for r in rows if r["valid"] is False]
    if invalid:
        lines = [f"{len(invalid)} solution(s) claimed by a planner FAILED re-simulation and count as "
                 f"failures:"]
        lines += [f"  {r['planner']} on {r['scenario']} trial {r['trial']}: {r['validation']}"
                  for r in invalid[:50]]
        if len(invalid) > 50:
            lines.append(f"  ... and {len(invalid) - 50} more (status 'invalid' in results.csv)")
        sections.append(Section(f"{title}: INVALID SOLUTIONS", "\n".join(lines), warn=True))
    crashes = [r for r in rows if r["status"] == "crash"]
    if crashes:
        lines = [f"{len(crashes)} trial(s) crashed (counted as failures):"]
        lines += [f"  {r['planner']} on {r['scenario']} trial {r['trial']}: {r['error']}"
                  for r in crashes[:20]]
        if len(crashes) > 20:
            lines.append(f"  ... and {len(crashes) - 20} more")
        sections.append(Section(f"{title}: crashed trials", "\n".join(lines), warn=True))

    # the paper's table
    paper = PAPER_SUCCESS_120S.get(robot, {})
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
    show_paper = any(p in paper for p in planners)
    if show_paper:
        body.append(["Paper (average, 120 s)"]
                    + [f"{paper[p]:.1f}%" if p in paper else "–" for p in planners])
    note = (f"Success rate (95 % Wilson interval) · mean ± std time to solution over the successful trials. "
            f"{'/'.join(map(str, trials)) or 0} trial(s) per cell, time limit "
            f"{'/'.join(f'{x:g}' for x in limits)} s. Average: mean of the per-scenario success rates "
            f"(interval and time pooled over all trials).")
    if show_paper:
        note += " Paper: the published averages over its 15 test scenarios at 120 s (no per-scenario values)."
    sections.append(Section(f"{title}: success rate and time to solution",
                            table=Table(["Scenario"] + planners, body, note)))

    # per planner summary with medians
    body = []
    for p in planners:
        c = overall[p]
        lo, hi = wilson_interval(c.k, c.n)
        m, sd = _mean_std(c.times())
        med, mlo, mhi = bootstrap_median(c.times_with_failures())
        line = [p, c.n, c.k, f"{_fmt_pct(c.rate, 1)} {_fmt_ci(lo, hi, 1)}", _fmt_mean_std(m, sd),
                f"{_fmt_t(med)} [{_fmt_t(mlo)}, {_fmt_t(mhi)}]", c.count("invalid"), c.count("timeout"),
                c.count("crash"), c.count("late")]
        if show_paper:
            line.append(f"{paper[p]:.1f}%" if p in paper else "–")
        body.append(line)
    sections.append(Section(f"{title}: per planner", table=Table(
        ["Planner", "Trials", "Solved", "Success (95 % CI)", "Time mean ± std", "Median time [95 % CI]",
         "Invalid", "Timeouts", "Crashes", "Late"] + (["Paper (120 s)"] if show_paper else []), body,
        "Median time to solution counts failures as +∞ (∞ unless more than half the trials succeed); "
        f"its interval is a {N_BOOTSTRAP}-sample percentile bootstrap over trials.")))

    # success against budget
    budgets = [b for b in BUDGETS_S if b <= limit + 1e-9]
    if not budgets or budgets[-1] < limit - 1e-9:
        budgets.append(limit)
    body = [[p] + [_fmt_pct(success_at(overall[p].rows, b), 1) for b in budgets] for p in planners]
    sections.append(Section(f"{title}: success rate at a given budget", table=Table(
        ["Planner"] + [f"{b:g} s" for b in budgets], body,
        "Read off each trial's time to first solution in the one run (a trial solved after t counts "
        "as a failure at budget t).")))
    fig = f"success_vs_time_{robot}.png"
    from .plots import success_curve_png
    curves = [(p, np.sort(overall[p].times()), overall[p].n) for p in planners]
    figures[fig] = success_curve_png(curves, limit, f"{title}: success rate vs planning time",
                                     paper if limit >= 120 else None)
    sections.append(Section(f"{title}: success rate vs time", figure=fig,
                            text="Empirical CDF of the time to first solution over all trials of each "
                                 "planner (log time axis; failures never reach the curve).",
                            terminal=False))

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
                     _fmt_mean_std(*_mean_std(c.metric("smoothness")), "", 3)])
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
                         _fmt_mean_std(*_mean_std(c.metric("smoothness")), "", 3),
                         _fmt_count(c.rows, "iterations"), _fmt_count(c.rows, "tree_size")])
    sections.append(Section(f"{title}: details per scenario and planner", table=Table(
        ["Scenario", "Planner", "Trials", "Success", "Time", "Median [95 % CI]", "Length", "Duration",
         "Min clearance", "Smoothness", "Iterations", "Tree size"], body), terminal=False))

    if plots_dir is not None and plots_dir.is_dir():
        pngs = sorted(plots_dir.rglob("*.png"))
        if pngs:
            listing = "\n".join(f"plots/{p.relative_to(plots_dir)}" for p in pngs[:200])
            sections.append(Section(f"{title}: per-trial plots", terminal=False,
                                    text=f"{len(pngs)} PNG(s) of each trial's tree and path under plots/:\n"
                                         + listing))
    return sections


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
    rows = read_results(out_dir)
    if not rows:
        raise ValueError(f"{out_dir / 'results.csv'} has no finished trials yet")
    figures: dict[str, bytes] = {}
    sections: list[Section] = []
    robots = _ordered([r["robot"] for r in rows], ["car", "ant"])
    # planners in the order the runs named them, then the paper's order, then as they appear
    order = [p for run in read_sidecar(out_dir).get("runs", [])
             for p in (run.get("config") or {}).get("planners", [])]
    order = list(dict.fromkeys(order + list(PAPER_ORDER)))
    for robot in robots:
        sub = [r for r in rows if r["robot"] == robot]
        sections += _robot_sections(robot, sub, reference, figures, out_dir / "plots", order)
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
