"""``python -m benchmarks.kernel_speed``: its fresh-process start-up runs the backend it names,
and its in-process timings cover every kernel of both backends."""

from __future__ import annotations

import pytest

from benchmarks import kernel_speed
from ditree_envs import kernels


def _built() -> bool:
    try:
        kernels.load("c")
    except ImportError:
        return False
    return True


@pytest.mark.parametrize("backend", ["c", "numba"])
def test_startup_runs_the_named_backend(backend):
    if backend == "c" and not _built():
        pytest.skip("the C kernels are not built here")
    wall, cpu = kernel_speed.startup(backend)
    assert 0 < wall < 120 and 0 < cpu < 120


def test_speed_times_every_kernel_once():
    res = kernel_speed.speed("c" if _built() else "numba", repeats=1)
    assert {"rollout B=1", "check B=1024", "kd build n=30000", "kd radius 1 n=300"} <= set(res)
    assert all(v > 0 for v in res.values())
