"""Append-only results file and the run sidecar.

``DIR/results.csv`` holds one row per finished trial, written (flushed and fsync'ed) as each trial
ends, keyed by ``(robot, planner, scenario, trial)``. A rerun on the same folder skips the keys
already present, so a run killed with ``kill -9`` loses at most the trials that were in flight;
a torn last line (the process died mid-write) is cut off when the file is reopened.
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
import socket
import subprocess
import sys
import time
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

RESULTS_FILE = "results.csv"
SIDECAR_FILE = "run.json"
LOCK_FILE = ".lock"

KEY = ("robot", "planner", "scenario", "trial")

#: Column order of ``results.csv``. See docs/benchmark.md for what each one means.
COLUMNS = [
    "robot", "planner", "scenario", "trial", "seed", "status", "success", "valid",
    "time_to_solution_s", "cold_time_to_solution_s", "path_length_m", "path_duration_s",
    "min_clearance_m", "smoothness", "iterations", "tree_size", "implementation", "time_limit_s",
    "plan_wall_s", "trial_wall_s", "setup_s", "prepare_s", "cold_setup_s", "policy_load_s",
    "time_sampling_s", "time_propagation_s", "time_collision_s", "time_nearest_neighbour_s",
    "path_steps", "goal_distance_m", "peak_rss_mb", "params", "error", "validation", "extra", "host",
    "finished_at",
]
BOOL_COLUMNS = {"success", "valid"}
INT_COLUMNS = {"trial", "seed", "iterations", "tree_size", "path_steps"}
TEXT_COLUMNS = {"robot", "planner", "scenario", "status", "implementation", "params", "error",
                "validation", "extra", "host", "finished_at"}
#: What ``status`` can say about a trial.
STATUSES = ("solved", "failed", "timeout", "late", "invalid", "crash")

#: Distributions whose versions go into the sidecar (read from metadata, nothing is imported).
PACKAGES = ("ditree", "numpy", "scipy", "numba", "gymnasium", "gymnasium-robotics", "mujoco", "ompl",
            "torch", "minari", "ray", "matplotlib", "casadi")


class StoreError(RuntimeError):
    """A results folder that cannot be used (another run holds it, or a foreign results file)."""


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
    """Inverse of :func:`format_value` for a known column (missing -> None / nan)."""
    if column in TEXT_COLUMNS:
        return text
    if column in BOOL_COLUMNS:
        return {"True": True, "False": False}.get(text)
    if text == "":
        return None if column in INT_COLUMNS else float("nan")
    if column in INT_COLUMNS:
        return int(float(text))
    return float(text)


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a ``results.csv`` (or of the folder holding one), typed, the first of any duplicate key kept.

    Unknown columns are kept as text, so a file from a newer version still reads.
    """
    path = Path(path)
    if path.is_dir():
        path = path / RESULTS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no results file at {path}")
    text = path.read_text()
    if text and not text.endswith("\n"):  # torn last line of a killed run
        text = text[: text.rfind("\n") + 1]
    rows, seen = [], set()
    for raw in csv.DictReader(io.StringIO(text)):
        if None in raw or any(v is None for v in raw.values()):
            continue  # a row with the wrong number of fields
        row = {k: parse_value(k, v) for k, v in raw.items()}
        key = trial_key(row)
        if key in seen:
            continue
        seen.add(key)
        rows.append(row)
    return rows


class ResultStore:
    """The results folder of one benchmark: an append-only CSV plus the JSON sidecar.

    Use as a context manager; it holds an exclusive lock on the folder so that two runs cannot
    write the same file at once.
    """

    def __init__(self, out_dir: str | Path):
        self.dir = Path(out_dir)
        self.path = self.dir / RESULTS_FILE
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
            self._repair_tail()
            with open(self.path, newline="") as fh:
                header = next(csv.reader(fh), None)
            if header is None:
                self.path.unlink()
            elif header != COLUMNS:
                missing = [c for c in COLUMNS if c not in header]
                raise StoreError(f"{self.path} was written with other columns (missing {missing}); "
                                 f"use a new --out folder")
            else:
                self.rows_read = read_results(self.path)
                self.done = {trial_key(r) for r in self.rows_read}
        new = not self.path.exists()
        self._fh = open(self.path, "a", newline="")
        if new:
            self._write_line(COLUMNS)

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

    def _repair_tail(self) -> None:
        """Cut off a torn last line left by a process killed in the middle of a write."""
        with open(self.path, "rb+") as fh:
            data = fh.read()
            if data and not data.endswith(b"\n"):
                fh.truncate(data.rfind(b"\n") + 1)

    # --- writing ----------------------------------------------------------------------------
    def _write_line(self, values: Iterable[str]) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(list(values))
        self._fh.write(buf.getvalue())
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def append(self, row: dict[str, Any]) -> None:
        """Write one finished trial (durably) and mark its key done."""
        key = trial_key(row)
        if key in self.done:
            return
        unknown = set(row) - set(COLUMNS)
        if unknown:
            raise KeyError(f"unknown result columns {sorted(unknown)}")
        self._write_line(format_value(row.get(c)) for c in COLUMNS)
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
