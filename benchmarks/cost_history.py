"""An anytime planner's cost over time: checking, storing and reading ``PlanResult.cost_history``.

A history is ``[[t_s, cost], ...]``: each improvement of the best path, ``t_s`` seconds after the
``plan()`` call (the first entry is the first solution), ``cost`` in the unit ``cost_metric``
names (:data:`planners.base.COST_METRICS`). The trial process hands it over as plain floats
(:func:`history_payload`), the supervisor checks it (:func:`check_history`) and writes it to
``results.csv`` as compact JSON (:func:`encode_history`); :func:`decode_history` reads a cell back
and :func:`best_at` evaluates the best cost as a step function of time.
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Sequence
from typing import Any

#: What each of :data:`planners.base.COST_METRICS` measures, and its unit (for axis labels).
METRIC_UNITS = {"duration_s": ("path duration", "s"), "length_m": ("path length", "m")}
#: A longer history is thinned to this many entries (the first and the last always kept).
MAX_ENTRIES = 1000
#: Significant digits of the stored times and costs.
DIGITS = 6
#: How much a "best" cost may rise from one entry to the next (relative) before it is malformed.
RISE_TOLERANCE = 1e-9


def history_payload(obj: Any) -> list[list[float]] | str:
    """The history a planner returned as ``[[float, float], ...]`` (picklable), or a string saying
    why it is no such list (the supervisor records that and drops it). Runs in the trial process."""
    if obj is None:
        return []
    try:
        entries = list(obj)
    except TypeError:
        return f"not a list but {type(obj).__name__}"
    out = []
    for i, entry in enumerate(entries):
        try:
            t, cost = entry
            out.append([float(t), float(cost)])
        except (TypeError, ValueError):
            return f"entry {i} is not a [t, cost] pair of numbers: {entry!r:.80}"
    return out


def check_history(history: list[list[float]] | str, metric: str, limit_s: float,
                  solved: bool) -> tuple[list[list[float]], str, str]:
    """A history as the supervisor keeps it: ``(history, metric, note)``.

    A malformed history is dropped (empty history and metric) and ``note`` says why: entries that
    are not finite numbers, times that go backwards or fall outside ``[0, limit_s]`` (the budget
    plus the grace), a best cost that rises, an unknown ``metric``, or a history from a planner
    that claims no solution. A history longer than :data:`MAX_ENTRIES` is thinned (noted too).
    """
    if isinstance(history, str):
        return [], "", f"cost_history dropped: {history}"
    if not history:
        return [], "", ""
    from planners.base import COST_METRICS

    why = ""
    if not solved:
        why = "the planner claims no solution"
    elif metric not in COST_METRICS:
        why = f"unknown cost_metric {metric!r} (expected one of {', '.join(COST_METRICS)})"
    else:
        for i, (t, cost) in enumerate(history):
            if not (math.isfinite(t) and math.isfinite(cost)):
                why = f"entry {i} [{t}, {cost}] is not finite"
            elif cost < 0:
                why = f"entry {i} has a negative cost {cost:g}"
            elif not 0.0 <= t <= limit_s:
                why = f"entry {i} at t = {t:g} s is outside [0, {limit_s:g}] s"
            elif i and t < history[i - 1][0]:
                why = f"entry {i} at t = {t:g} s is before entry {i - 1} ({history[i - 1][0]:g} s)"
            elif i and cost > history[i - 1][1] * (1 + RISE_TOLERANCE):
                why = f"entry {i}'s best cost {cost:g} is above entry {i - 1}'s ({history[i - 1][1]:g})"
            if why:
                break
    if why:
        return [], "", f"cost_history dropped: {why}"
    note = ""
    if len(history) > MAX_ENTRIES:
        note = f"cost_history thinned from {len(history)} to {MAX_ENTRIES} entries"
        history = thin(history, MAX_ENTRIES)
    return [list(e) for e in history], metric, note


def thin(history: Sequence[Sequence[float]], n: int) -> list[list[float]]:
    """``n`` entries of a history at evenly spaced indices, the first and the last included."""
    last = len(history) - 1
    picks = sorted({round(j * last / (n - 1)) for j in range(n)})
    return [list(history[i]) for i in picks]


def _round(x: float) -> float | int:
    value = float(format(x, f".{DIGITS}g"))
    return int(value) if value.is_integer() and abs(value) < 1e15 else value


def encode_history(history: Sequence[Sequence[float]]) -> str:
    """A history as its ``results.csv`` cell: compact JSON, numbers to :data:`DIGITS` significant
    digits; '' for none."""
    if not history:
        return ""
    return json.dumps([[_round(t), _round(c)] for t, c in history], separators=(",", ":"))


def decode_history(text: Any) -> list[list[float]]:
    """A ``cost_history`` cell as ``[[t, cost], ...]``; ``[]`` for an empty cell or one that is not
    such a list."""
    if isinstance(text, list):
        return text
    if not isinstance(text, str) or not text:
        return []
    try:
        value = json.loads(text)
        return [[float(t), float(c)] for t, c in value]
    except (ValueError, TypeError):
        return []


def best_at(history: Sequence[Sequence[float]], t: float) -> float:
    """The best cost at time ``t`` (the last entry at or before it); nan before the first solution."""
    i = bisect.bisect_right([e[0] for e in history], t)
    return float(history[i - 1][1]) if i else float("nan")


def metric_label(metric: str) -> str:
    """An axis label for a metric: ``"path duration [s]"``."""
    what, unit = METRIC_UNITS.get(metric, (metric or "cost", ""))
    return f"{what} [{unit}]" if unit else what
