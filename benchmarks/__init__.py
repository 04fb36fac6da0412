"""The benchmark harness: runs planners on scenarios, validates, stores and reports.

``ditree-bench`` (:mod:`benchmarks.cli`) is the command line; :func:`benchmarks.runner.run_benchmark`
is the same run from Python. Results go to one append-only ``results.csv`` per output folder
(:mod:`benchmarks.store`), every returned solution is re-simulated by :mod:`benchmarks.validate`,
and :mod:`benchmarks.report` turns a folder into the paper's table, curves and an HTML page;
:func:`load_results` gives a folder's trials as a typed pandas DataFrame.
"""

from .analysis import load_results

__all__ = ["load_results"]
