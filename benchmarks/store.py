"""Append-only results file and the run sidecar.

``DIR/results.csv`` holds one row per finished trial, written (flushed and fsync'ed) as each trial
ends, keyed by ``(robot, planner, scenario, trial)``. A rerun on the same folder skips the keys
already present, so a run killed with ``kill -9`` loses at most the trials that were in flight.
The file is read record by record (:func:`scan_results`): a torn row (the process died
mid-write), a block of NUL bytes (a crash of the machine) or a cell that does not parse is
skipped with a warning, the rows after it are kept, and a torn tail is cut off when the file is
reopened, so the next row starts on a line of its own; the trials lost that way run again.
``DIR/run.json`` records, for every invocation, the machine, the package versions, the git
commit, the command line and the planner parameters.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import re
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

RESULTS_FILE = "results.csv"
SIDECAR_FILE = "run.json"
LOCK_FILE = ".lock"


def artefact_stem(planner: str, scenario: str, trial: int) -> str:
    """``<planner>/<scenario>_NNN``: where a trial's plot and logs go under the results folder
    (characters other than letters, digits, ``_``, ``.`` and ``-`` become ``_``)."""
    safe = [re.sub(r"[^\w.-]", "_", x) for x in (planner, scenario or "-")]
    return f"{safe[0]}/{safe[1]}_{int(trial):03d}"


#: Where a trial's validated path goes under the results folder: its actions, ``[T, m]`` float64
#: in NumPy's ``.npy`` format, the ones the validator re-simulated from the scenario's start
#: (cut at the first goal step), so the path can be rebuilt exactly without planning it again.
PATHS_DIR = "paths"


def path_file(planner: str, scenario: str, trial: int) -> str:
    """``paths/<planner>/<scenario>_NNN.npy``, relative to the results folder."""
    return f"{PATHS_DIR}/{artefact_stem(planner, scenario, trial)}.npy"


def encode_actions(actions) -> bytes:
    """``actions[T, m]`` as the bytes of a ``.npy`` file (float64, no pickle)."""
    import numpy as np

    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(actions, dtype=np.float64), allow_pickle=False)
    return buf.getvalue()


def read_actions(directory: str | Path, planner: str, scenario: str, trial: int):
    """A trial's recorded actions (``[T, m]`` float64), or None when the folder has none for it
    (a folder written before paths were kept, or a trial that was not solved). ValueError
    naming the file when it is there but not a 2-D float array (a damaged file)."""
    import numpy as np

    target = Path(directory) / path_file(planner, scenario, trial)
    if not target.is_file():
        return None
    try:
        actions = np.load(target, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"{target}: not a readable .npy file of actions ({exc})") from None
    if actions.ndim != 2 or actions.dtype.kind != "f":
        raise ValueError(f"{target}: expected a 2-D float array of actions, got shape "
                         f"{actions.shape} and dtype {actions.dtype}")
    return actions


KEY = ("robot", "planner", "scenario", "trial")

#: Column order of ``results.csv``. See docs/benchmark.md for what each one means.
COLUMNS = [
    "robot", "planner", "scenario", "trial", "seed", "status", "success", "valid",
    "time_to_solution_s", "cold_time_to_solution_s", "path_length_m", "path_duration_s",
    "min_clearance_m", "smoothness", "iterations", "tree_size", "implementation", "time_limit_s",
    "plan_wall_s", "trial_wall_s", "setup_s", "prepare_s", "cold_setup_s", "policy_load_s",
    "time_sampling_s", "time_propagation_s", "time_collision_s", "time_nearest_neighbour_s",
    "path_steps", "goal_distance_m", "peak_rss_mb", "cost_metric", "cost_history", "params", "error",
    "validation", "extra", "host", "finished_at",
]
BOOL_COLUMNS = {"success", "valid"}
INT_COLUMNS = {"trial", "seed", "iterations", "tree_size", "path_steps"}
TEXT_COLUMNS = {"robot", "planner", "scenario", "status", "implementation", "params", "error",
                "validation", "extra", "host", "finished_at", "cost_metric", "cost_history"}
#: What ``status`` can say about a trial.
STATUSES = ("solved", "failed", "timeout", "late", "invalid", "crash")

#: Distributions whose versions go into the sidecar (read from metadata, nothing is imported).
PACKAGES = ("ditree", "numpy", "scipy", "numba", "gymnasium", "gymnasium-robotics", "mujoco", "ompl",
            "torch", "minari", "ray", "matplotlib", "casadi")


class StoreError(RuntimeError):
    """A results folder that cannot be used (another run holds it, or a foreign results file)."""


class StoreWarning(UserWarning):
    """Lines of a results file that hold no trial were skipped or cut off (their trials rerun)."""


def trial_key(row: dict[str, Any]) -> tuple[str, str, str, int]:
    return (str(row["robot"]), str(row["planner"]), str(row["scenario"]), int(row["trial"]))


def format_value(value: Any) -> str:
    """A cell as text: '' for missing values, compact floats, True/False for booleans."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "True" if value else "False"
    if isinstance(value, float):
        return "" if math.isnan(value) else format(value, ".7g")
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # numpy scalars
        return format_value(value.item())
    return str(value)


def parse_value(column: str, text: str) -> Any:
    """Inverse of :func:`format_value` for a known column (missing -> None / nan); a column this
    version does not know is kept as text.

    Raises:
        ValueError: a cell that is not what its column holds (``abc`` in a number column).
    """
    if column in TEXT_COLUMNS or column not in COLUMNS:
        return text
    if column in BOOL_COLUMNS:
        if text not in ("True", "False", ""):
            raise ValueError(f"{column} must be True, False or empty")
        return {"True": True, "False": False}.get(text)
    if text == "":
        return None if column in INT_COLUMNS else float("nan")
    try:
        return int(float(text)) if column in INT_COLUMNS else float(text)
    except (ValueError, OverflowError):
        raise ValueError(f"{column} is not a number") from None


def _typed_row(header: list[str], fields: list[str]) -> dict[str, Any]:
    """One record as a typed row; a ValueError says why it is not a trial of this file."""
    if any("\0" in v for v in fields):
        raise ValueError("NUL bytes")
    if len(fields) != len(header):
        raise ValueError("a wrong number of fields")
    row = {k: parse_value(k, v) for k, v in zip(header, fields)}
    if not all(row.get(k) for k in KEY[:3]) or row.get("trial") is None or row["trial"] < 0:
        raise ValueError("no robot, planner, scenario or trial")
    if row.get("status", "solved") not in STATUSES:
        raise ValueError("no known status")
    return row


@dataclass
class Scan:
    """What :func:`scan_results` found in a results file.

    Attributes:
        header: the column names (None for an empty file).
        rows: the typed rows, the first of any duplicate key kept.
        damaged: ``(first line, last line, why)`` (1-based; the reasons joined by "; ") of each
            run of lines that hold no trial: a row torn by a kill, garbage (NUL blocks after a
            crash), a cell that does not parse.
        clean_end: the byte offset just past the last good record (or the header): what follows
            is a torn or garbled tail.
    """

    header: list[str] | None
    rows: list[dict[str, Any]] = field(default_factory=list)
    damaged: list[tuple[int, int, str]] = field(default_factory=list)
    clean_end: int = 0


def scan_results(data: bytes, key=trial_key) -> Scan:
    """Parse a results file record by record, resynchronising at the next line after damage.

    ``key`` maps a row to its identity (duplicates after the first are dropped); another
    append-only file of the folder (``tracking.csv``) passes its own.

    Every record starts at a line start. A record that does not parse as a trial (wrong number of
    fields, NUL bytes, bad UTF-8, a cell that is not a number, no final newline) is skipped one
    line at a time, so a torn multi-line error field cannot swallow the rows after it.
    """
    lines = data.split(b"\n")   # the last piece is b"" when the file ends with a newline
    starts = [0]
    for ln in lines:
        starts.append(starts[-1] + len(ln) + 1)

    def record_at(i: int) -> tuple[list[str] | None, int]:
        """The fields of the record starting at line ``i`` (None: none) and the lines it spans."""
        def text_lines():
            for j in range(i, len(lines) - 1):   # only newline-terminated lines
                yield lines[j].decode("utf-8") + "\n"
        reader = csv.reader(text_lines())
        try:
            return next(reader), reader.line_num
        except (UnicodeDecodeError, csv.Error, StopIteration):
            return None, max(reader.line_num, 1)

    scan = Scan(None)
    bad: list[tuple[int, str]] = []
    seen: set[tuple[str, str, str, int]] = set()
    i, last = 0, len(lines) - 1
    while i < last:
        if not lines[i].strip():
            i += 1
            continue
        fields, n = record_at(i)
        if scan.header is None:
            if fields is None or any("\0" in v for v in fields):
                bad.append((i, "not a CSV header"))
                i += 1
                continue
            scan.header, scan.clean_end = fields, starts[i + n]
            i += n
            continue
        try:
            if fields is None:
                raise ValueError("not a CSV record")
            row = _typed_row(scan.header, fields)
        except ValueError as exc:
            bad.append((i, str(exc)))
            i += 1
            continue
        row_key = key(row)
        if row_key not in seen:
            seen.add(row_key)
            scan.rows.append(row)
        scan.clean_end = starts[i + n]
        i += n
    if lines[last]:
        bad.append((last, "no final newline"))
    for i, why in bad:  # runs of consecutive damaged lines, 1-based, with their reasons
        if scan.damaged and scan.damaged[-1][1] == i:
            first, _, whys = scan.damaged[-1]
            scan.damaged[-1] = (first, i + 1, whys if why in whys.split("; ") else f"{whys}; {why}")
        else:
            scan.damaged.append((i + 1, i + 1, why))
    return scan


def _damage_note(path: Path, damaged: list[tuple[int, int, str]], cut: bool = False) -> str:
    """A one-paragraph warning about the lines that held no trial."""
    parts = [f"line {a} ({why})" if a == b else f"lines {a}-{b} ({why})" for a, b, why in damaged[:5]]
    more = f" and {len(damaged) - 5} more" if len(damaged) > 5 else ""
    what = "cut off a torn or garbled tail" if cut else "skipped damaged lines"
    return (f"{path}: {what}: {', '.join(parts)}{more}; the trials there are not counted, and a "
            f"resumed run runs them again")


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a ``results.csv`` (or of the folder holding one), typed, the first of any duplicate key kept.

    Unknown columns are kept as text, so a file from a newer version still reads. Lines that
    hold no trial (a torn row, garbage, a cell that does not parse) are skipped with a
    :class:`StoreWarning`; the rows after them are kept.
    """
    path = Path(path)
    if path.is_dir():
        path = path / RESULTS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no results file at {path}")
    scan = scan_results(path.read_bytes())
    if scan.header is None:
        return []
    missing = [k for k in KEY if k not in scan.header]
    if missing:
        raise ValueError(f"{path} is not a results file (no column {', '.join(missing)})")
    if scan.damaged:
        warnings.warn(_damage_note(path, scan.damaged), StoreWarning, stacklevel=2)
    return scan.rows


class ResultStore:
    """The results folder of one benchmark: an append-only CSV plus the JSON sidecar.

    Use as a context manager; it holds an exclusive lock on the folder so that two runs cannot
    write the same file at once. ``file_name``, ``columns`` and ``key`` make it the store of
    another append-only table of the folder (``ditree-bench track``'s ``tracking.csv``).
    """

    def __init__(self, out_dir: str | Path, file_name: str = RESULTS_FILE,
                 columns: list[str] = COLUMNS, key=trial_key):
        self.dir = Path(out_dir)
        self.path = self.dir / file_name
        self.columns = list(columns)
        self.key = key
        self._fh = None
        self._lock = None
        self.done: set[tuple[str, str, str, int]] = set()
        self.rows_read: list[dict[str, Any]] = []

    # --- opening and closing ----------------------------------------------------------------
    def __enter__(self) -> ResultStore:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        self._acquire_lock()
        if self.path.exists():
            data = self.path.read_bytes()
            scan = scan_results(data, self.key)
            if scan.header is None and scan.damaged:
                raise StoreError(f"{self.path} holds no CSV header: "
                                 f"{_damage_note(self.path, scan.damaged)}; move it away or use a "
                                 f"new --out folder")
            if scan.header is None:
                self.path.unlink()
            elif scan.header != self.columns and set(scan.header) < set(self.columns):
                self._upgrade(scan)  # written before some columns existed
                self.rows_read = scan.rows
                self.done = {self.key(r) for r in self.rows_read}
            elif scan.header != self.columns:
                missing = [c for c in self.columns if c not in scan.header]
                raise StoreError(f"{self.path} was written with other columns (missing {missing}); "
                                 f"use a new --out folder")
            else:
                self._report_damage(scan, data)
                self.rows_read = scan.rows
                self.done = {self.key(r) for r in self.rows_read}
        new = not self.path.exists()
        self._fh = open(self.path, "a", newline="")
        if new:
            self._write_line(self.columns)

    def _upgrade(self, scan: Scan) -> None:
        """Rewrite a results file whose columns are a subset of :data:`COLUMNS` (an older ditree)
        with the current header, the new columns empty, atomically; damaged lines are dropped
        with a warning, as on any reopen. A folder from an older version can then be resumed."""
        if scan.damaged:
            warnings.warn(_damage_note(self.path, scan.damaged), StoreWarning, stacklevel=3)
        tmp = self.path.with_name(self.path.name + ".upgrade.tmp")
        with open(tmp, "w", newline="") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(self.columns)
            for row in scan.rows:
                writer.writerow([format_value(row.get(c)) for c in self.columns])
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)
        added = [c for c in self.columns if c not in scan.header]
        warnings.warn(f"{self.path}: written by an older ditree; added the columns {added} (empty in "
                      f"its {len(scan.rows)} rows)", StoreWarning, stacklevel=3)

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def _acquire_lock(self) -> None:
        self._lock = open(self.dir / LOCK_FILE, "w")
        try:
            import fcntl
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # not POSIX: no lock
            return
        except OSError:
            self._lock.close()
            self._lock = None
            raise StoreError(f"another ditree-bench run is writing to {self.dir}") from None

    def _report_damage(self, scan: Scan, data: bytes) -> None:
        """Cut off a torn or garbled tail (left by a process killed in the middle of a write, so
        that the next row starts on a line of its own) and warn about every damaged line."""
        line = 1 + data[:scan.clean_end].count(b"\n")
        tail = [d for d in scan.damaged if d[0] >= line]
        inside = [d for d in scan.damaged if d[0] < line]
        if scan.clean_end < len(data):
            with open(self.path, "rb+") as fh:
                fh.truncate(scan.clean_end)
                os.fsync(fh.fileno())
            warnings.warn(_damage_note(self.path, tail, cut=True), StoreWarning, stacklevel=3)
        if inside:
            warnings.warn(_damage_note(self.path, inside), StoreWarning, stacklevel=3)

    # --- writing ----------------------------------------------------------------------------
    def _write_line(self, values: Iterable[str]) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(list(values))
        self._fh.write(buf.getvalue())
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def append(self, row: dict[str, Any]) -> None:
        """Write one finished trial (durably) and mark its key done."""
        key = self.key(row)
        if key in self.done:
            return
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"unknown result columns {sorted(unknown)}")
        self._write_line(format_value(row.get(c)) for c in self.columns)
        self.done.add(key)

    def write_file(self, relpath: str, data: bytes | str) -> Path:
        """Write an artefact (a plot, an error log) under the results folder."""
        target = self.dir / relpath
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data.encode() if isinstance(data, str) else data)
        return target

    # --- the sidecar ------------------------------------------------------------------------
    def record_run(self, entry: dict[str, Any]) -> int:
        """Append an invocation record to ``run.json``; returns its index."""
        side = self.read_sidecar()
        side.setdefault("runs", []).append(entry)
        self._write_sidecar(side)
        return len(side["runs"]) - 1

    def update_run(self, index: int, **fields: Any) -> None:
        side = self.read_sidecar()
        side["runs"][index].update(fields)
        self._write_sidecar(side)

    def read_sidecar(self) -> dict[str, Any]:
        return read_sidecar(self.dir)

    def _write_sidecar(self, side: dict[str, Any]) -> None:
        tmp = self.dir / (SIDECAR_FILE + ".tmp")
        tmp.write_text(json.dumps(side, indent=2, default=str) + "\n")
        os.replace(tmp, self.dir / SIDECAR_FILE)


def read_sidecar(out_dir: str | Path) -> dict[str, Any]:
    p = Path(out_dir) / SIDECAR_FILE
    if not p.is_file():
        return {"runs": []}
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError:
        return {"runs": []}


# --- what the sidecar records about the machine ---------------------------------------------
def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _git(*args: str) -> str | None:
    root = Path(__file__).resolve().parent.parent
    try:
        res = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def _memory_gb() -> float | None:
    try:
        return round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError, AttributeError):
        return None


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def machine_info() -> dict[str, Any]:
    """Host, OS, CPU, memory, Python, package versions and git commit of this checkout."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "memory_gb": _memory_gb(),
        "python": sys.version.split()[0],
        "packages": package_versions(),
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
    }


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")
