"""Benchmark results as a pandas DataFrame, for analysis in a notebook or a script.

:func:`load_results` reads a results folder through :func:`benchmarks.store.read_results` (so
damaged lines are skipped the same way, with a :class:`benchmarks.store.StoreWarning`) and gives
every known column its type.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .cost_history import decode_history
from .store import BOOL_COLUMNS, COLUMNS, INT_COLUMNS, TEXT_COLUMNS, read_results

if TYPE_CHECKING:
    import pandas as pd

#: Text columns that hold a JSON object; they come back parsed into dicts.
JSON_COLUMNS = ("params", "extra")
#: Text columns that hold a JSON list; they come back parsed into lists (``[]`` when empty).
LIST_COLUMNS = ("cost_history",)


def _parse_json(text: Any) -> dict:
    """A JSON cell as a dict: ``{}`` for an empty cell, ``{"_raw": text}`` for one that is not JSON."""
    if not isinstance(text, str) or not text:
        return {}
    try:
        value = json.loads(text)
    except ValueError:
        return {"_raw": text}
    return value if isinstance(value, dict) else {"_raw": text}


def load_results(path: str | Path) -> pd.DataFrame:
    """The rows of a results folder (or ``results.csv``) as a DataFrame with typed columns.

    ``success`` and ``valid`` are pandas' nullable ``boolean`` (``valid`` is missing for a trial
    that claimed no solution), the integer columns nullable ``Int64``, the times and other
    numbers ``float64`` (NaN where missing), ``params`` and ``extra`` dicts, ``cost_history`` a
    list of ``[t_s, cost]`` pairs (``[]`` when the trial has none), the other text
    columns strings ('' where missing). The columns come in :data:`benchmarks.store.COLUMNS`'
    order, each one present even when an older file lacks it, then any column this version does
    not know, as text.
    """
    import pandas as pd

    rows = read_results(path)
    extra_columns = [c for c in (rows[0] if rows else ()) if c not in COLUMNS]
    columns = COLUMNS + extra_columns
    frame = pd.DataFrame.from_records(rows, columns=columns)
    for col in frame.columns:
        if col in JSON_COLUMNS:
            frame[col] = frame[col].map(_parse_json).astype(object)
        elif col in LIST_COLUMNS:
            frame[col] = pd.Series([decode_history(v) for v in frame[col]], index=frame.index,
                                   dtype=object)
        elif col in BOOL_COLUMNS:
            frame[col] = frame[col].astype("boolean")
        elif col in INT_COLUMNS:
            frame[col] = frame[col].astype("Int64")
        elif col in TEXT_COLUMNS or col not in COLUMNS:
            frame[col] = frame[col].fillna("").astype(str)
        else:
            frame[col] = frame[col].astype("float64")
    return frame
