"""The supervisor: runs trial processes, at most ``workers`` at once, and hard-kills overruns.

Each trial is a fresh ``spawn`` interpreter (:func:`benchmarks.trial_process._child_main`); its
output goes to a log file in a per-user folder while it runs, and comes back in the outcome.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import socket
import tempfile
import time
from collections import deque
from collections.abc import Callable
from multiprocessing import connection as mp_connection
from pathlib import Path

from .trial_process import _child_main
from .trials import TrialSpec

#: Thread-count variables set to 1 for trial processes (two threads on two contended cores ran
#: 10x slower here; one trial per core is the unit of parallelism).
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")
LOG_TAIL_BYTES = 20_000


_CONTEXT = None


def _mp_context():
    """The ``spawn`` context: each trial a fresh interpreter, one thread per numeric library."""
    global _CONTEXT
    if _CONTEXT is None:
        for var in THREAD_VARS:
            os.environ[var] = "1"
        _CONTEXT = mp.get_context("spawn")
    return _CONTEXT


def _log_dir() -> Path:
    """Where trial processes write their output while they run; a supervisor that was killed
    leaves its files here, and the next one removes them (:func:`_clean_stale_logs`)."""
    d = Path(tempfile.gettempdir()) / f"ditree-trial-logs-{os.getuid() if hasattr(os, 'getuid') else 0}"
    d.mkdir(exist_ok=True)
    return d


def _clean_stale_logs() -> int:
    """Remove trial logs of supervisors that are no longer running; returns how many."""
    removed = 0
    for f in _log_dir().glob("trial-*.log"):
        try:
            pid = int(f.name.split("-")[1])
            os.kill(pid, 0)
            continue  # its supervisor is alive
        except (ValueError, IndexError):
            pass
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        try:
            f.unlink()
            removed += 1
        except OSError:
            pass
    return removed


class _TrialProcess:
    """One running trial, seen from the supervisor."""

    def __init__(self, ctx, spec: TrialSpec, mode: str):
        self.spec = spec
        fd, self.log_path = tempfile.mkstemp(prefix=f"trial-{os.getpid()}-", suffix=".log", dir=_log_dir())
        os.close(fd)
        reader, writer = ctx.Pipe(duplex=False)
        life_r, self.lifeline = ctx.Pipe(duplex=False)  # never written: closes when we die
        self.proc = ctx.Process(target=_child_main, args=(writer, life_r, spec, self.log_path, mode),
                                name=f"ditree-trial-{spec.planner}-{spec.trial}")
        self.t_start = time.monotonic()
        self.proc.start()
        writer.close()
        life_r.close()
        self.conn = reader
        self.phase = "setup"
        self.deadline = self.t_start + spec.setup_timeout_s
        self.setup_s = float("nan")
        self.prepare_s = float("nan")
        self.outcome: dict | None = None

    def on_readable(self) -> None:
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            self.proc.join(5)
            self.outcome = {"kind": "died", "exitcode": self.proc.exitcode, "phase": self.phase}
            return
        if msg.get("kind") == "started":
            self.phase = "plan"
            self.setup_s = float(msg["setup_s"])
            self.prepare_s = float(msg.get("prepare_s", float("nan")))
            self.deadline = time.monotonic() + self.spec.budget_s + self.spec.grace_s
            return
        self.outcome = msg
        self.proc.join(10)

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(10)
        if self.outcome is None:
            self.outcome = {"kind": "timeout", "phase": self.phase}

    def close(self) -> dict:
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(10)
        self.conn.close()
        self.lifeline.close()
        out = self.outcome or {"kind": "died", "exitcode": self.proc.exitcode, "phase": self.phase}
        out.setdefault("setup_s", self.setup_s)
        out.setdefault("prepare_s", self.prepare_s)
        if "plan_started_monotonic" in out:
            out["cold_setup_s"] = float(out["plan_started_monotonic"]) - self.t_start
        out["spawned_monotonic"] = self.t_start  # the child's setup_marks are on this clock too
        out["trial_wall_s"] = time.monotonic() - self.t_start
        out["host"] = socket.gethostname()
        try:
            with open(self.log_path, "rb") as fh:
                fh.seek(0, os.SEEK_END)
                fh.seek(max(0, fh.tell() - LOG_TAIL_BYTES))
                out["log"] = fh.read().decode(errors="replace")
        except OSError:
            out["log"] = ""
        try:
            os.unlink(self.log_path)
        except OSError:
            pass
        return out


def run_isolated(specs: list[TrialSpec], workers: int, on_outcome: Callable[[TrialSpec, dict], None], *,
                 mode: str = "trial", tick: Callable[[int], None] | None = None) -> None:
    """Run each spec in its own process, at most ``workers`` at a time, hard-killing overruns.

    ``on_outcome(spec, outcome)`` is called in this process as each trial ends; ``tick(n_running)``
    about once a second (for a live progress bar).
    """
    ctx = _mp_context()
    _clean_stale_logs()
    pending = deque(specs)
    running: list[_TrialProcess] = []
    try:
        while pending or running:
            while pending and len(running) < workers:
                running.append(_TrialProcess(ctx, pending.popleft(), mode))
            wait_s = min(1.0, max(0.0, min(t.deadline for t in running) - time.monotonic()))
            ready = set(mp_connection.wait([t.conn for t in running], timeout=wait_s))
            for t in list(running):
                if t.conn in ready:
                    t.on_readable()
                if t.outcome is None and time.monotonic() >= t.deadline:
                    t.kill()
                if t.outcome is not None:
                    running.remove(t)
                    on_outcome(t.spec, t.close())
            if tick is not None:
                tick(len(running))
    finally:
        for t in running:
            t.kill()
            t.close()
