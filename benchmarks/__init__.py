"""The benchmark harness: runs planners on scenarios, validates, stores and reports.

``ditree-bench`` (:mod:`benchmarks.cli`) is the command line; :func:`benchmarks.runner.run_benchmark`
is the same run from Python. Results go to one append-only ``results.csv`` per output folder
(:mod:`benchmarks.store`), every returned solution is re-simulated by :mod:`benchmarks.validate`,
and :mod:`benchmarks.report` turns a folder into the paper's table, curves and an HTML page;
:func:`load_results` gives a folder's trials as a typed pandas DataFrame.

``load_results`` is imported on first use: every trial process imports this package (the
supervisor's main module and the trial code live in it), and its cold start should not pay for
the results store and the analysis module it never uses.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .analysis import load_results

__all__ = ["load_results"]


def __getattr__(name: str) -> Any:
    if name == "load_results":
        from .analysis import load_results
        return load_results
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
