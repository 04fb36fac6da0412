"""The compiled kernels: the C extension and the numba fallback give the same bits, both match
the numpy references, and a wrong call or a wrong backend choice is an error that says so."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

from ditree_envs import kernels
from ditree_envs.car import dynamics
from ditree_envs.car.robot import DISC_OFFSET, DISC_RADIUS
from ditree_envs.collision import DiscChecker
from ditree_envs.maze import Maze
from ditree_envs.point import robot as point

try:
    C = kernels.load("c")
except ImportError as exc:  # no compiler where the package was installed: numba runs alone
    C = None
    C_MISSING = str(exc)
N = kernels.load("numba")
needs_c = pytest.mark.skipif(C is None, reason="the C kernels are not built here")

MAP = [[1, 1, 1, 1, 1, 1],
       [1, 0, 0, 0, 0, 1],
       [1, 0, 1, 0, 0, 1],
       [1, 0, 0, 0, 1, 1],
       [1, 1, 1, 1, 1, 1]]


def _car_batch(rng, B=40, T=50):
    states = np.column_stack([rng.uniform(-3, 3, (B, 2)), rng.uniform(-4, 4, B), rng.uniform(0, 9, B),
                              rng.uniform(-1, 1, B), rng.uniform(-0.4, 0.4, B)])
    return states, rng.uniform(-14, 14, (B, T, 2))  # beyond the action limits: the clipping runs


@needs_c
def test_car_rollout_is_the_same_in_c_and_numba_and_matches_numpy():
    states, actions = _car_batch(np.random.default_rng(1))
    B, T = actions.shape[:2]
    outs = []
    for impl in (C, N):
        out = np.empty((B, T + 1, 6))
        impl.car_propagate(states, actions, dynamics.MODEL_VECTOR, B, T, out)
        outs.append(out)
    np.testing.assert_array_equal(outs[0], outs[1])
    np.testing.assert_allclose(outs[0], dynamics.propagate_numpy(states, actions), rtol=0, atol=1e-12)
    for b in range(3):
        s = tuple(states[b])
        for impl in (C, N):
            assert impl.car_step(*s, *actions[b, 0], dynamics.MODEL_VECTOR) == tuple(outs[0][b, 1])
    # the limits hold: v in [0, 10], D in [-1, 1], delta in [-0.4, 0.4]
    assert outs[0][..., 3].min() >= 0 and np.abs(outs[0][..., 4]).max() <= 1
    assert np.abs(outs[0][..., 5]).max() <= 0.4


@needs_c
def test_point_rollout_is_the_same_in_c_and_numba_and_matches_the_scalar_step():
    rng = np.random.default_rng(2)
    B, T = 30, 40
    states, actions = rng.uniform(-6, 6, (B, 4)), rng.uniform(-2, 2, (B, T, 2))
    outs = []
    for impl in (C, N):
        out = np.empty((B, T + 1, 4))
        impl.point_propagate(states, actions, point.MODEL_VECTOR, B, T, out)
        outs.append(out)
    np.testing.assert_array_equal(outs[0], outs[1])
    np.testing.assert_allclose(outs[0][0, 1], point.step_scalar(list(states[0]), list(actions[0, 0])),
                               rtol=0, atol=1e-12)


@needs_c
@pytest.mark.parametrize("radius", [0.0, 0.1, 0.35])
def test_disc_tests_are_the_same_in_c_numba_and_numpy(radius):
    maze = Maze.load(np.array(MAP))
    chk = DiscChecker(maze, radius)
    rng = np.random.default_rng(3)
    x0, x1, y0, y1 = maze.bounds
    xs = np.concatenate([rng.uniform(x0 - 0.5, x1 + 0.5, 4000), [np.nan, 0.0, np.inf]])
    ys = np.concatenate([rng.uniform(y0 - 0.5, y1 + 0.5, 4000), [0.0, np.nan, 0.0]])
    hits = []
    for impl in (C, N):
        out = np.empty(len(xs), dtype=np.bool_)
        impl.discs_hit(xs, ys, *chk.kernel_args, out)
        hits.append(out)
    np.testing.assert_array_equal(hits[0], hits[1])
    np.testing.assert_array_equal(hits[0], chk.collides_numpy(xs, ys))
    assert hits[0][-3:].all()  # NaN and infinite centres collide
    assert 0 < hits[0].sum() < len(xs)
    for i in range(0, 4000, 397):
        assert C.disc_hit(xs[i], ys[i], *chk.kernel_args) == N.disc_hit(xs[i], ys[i], *chk.kernel_args) \
            == hits[0][i]
    if radius == DISC_RADIUS:  # the car's footprint: two discs along the heading
        states = np.column_stack([xs[:4000], ys[:4000], rng.uniform(-4, 4, 4000), np.zeros(4000)])
        pair = []
        for impl in (C, N):
            out = np.empty(4000, dtype=np.bool_)
            impl.heading_pair_hits(states, 4, DISC_OFFSET, *chk.kernel_args, out)
            pair.append(out)
        np.testing.assert_array_equal(pair[0], pair[1])
        c, s = np.cos(states[:, 2]) * DISC_OFFSET, np.sin(states[:, 2]) * DISC_OFFSET
        np.testing.assert_array_equal(pair[0], chk.collides_numpy(xs[:4000] + c, ys[:4000] + s)
                                      | chk.collides_numpy(xs[:4000] - c, ys[:4000] - s))


@needs_c
def test_the_c_kernels_refuse_buffers_too_small_for_the_shapes():
    states, actions = _car_batch(np.random.default_rng(4), B=4, T=5)
    with pytest.raises(ValueError, match="out: a buffer of"):
        C.car_propagate(states, actions, dynamics.MODEL_VECTOR, 4, 5, np.empty((4, 5, 6)))
    with pytest.raises(ValueError, match="actions: a buffer of"):
        C.car_propagate(states, actions, dynamics.MODEL_VECTOR, 4, 6, np.empty((4, 7, 6)))
    with pytest.raises(ValueError, match="model"):
        C.car_propagate(states, actions, dynamics.MODEL_VECTOR[:10], 4, 5, np.empty((4, 6, 6)))
    chk = DiscChecker(Maze.load(np.array(MAP)), 0.1)
    code, w, h, *rest = chk.kernel_args
    with pytest.raises(ValueError, match="code: a buffer of"):
        C.disc_hit(0.0, 0.0, code[:5], w, h, *rest)
    with pytest.raises(ValueError, match="w and h must be positive"):
        C.disc_hit(0.0, 0.0, code, 0, h, *rest)
    with pytest.raises(ValueError, match="out: a buffer of"):
        C.discs_hit(np.zeros(10), np.zeros(10), *chk.kernel_args, np.empty(3, dtype=np.bool_))
    with pytest.raises(TypeError):  # a read-only output
        C.discs_hit(np.zeros(2), np.zeros(2), *chk.kernel_args, b"xx")


def test_the_default_backend_is_c_where_it_is_built():
    assert kernels.BACKEND == ("c" if C is not None else "numba")


def test_an_unknown_backend_choice_is_an_error_that_names_it():
    out = subprocess.run([sys.executable, "-c", "import ditree_envs.kernels"], capture_output=True, text=True,
                         env={**os.environ, "DITREE_KERNELS": "fortran"}, timeout=120)
    assert out.returncode != 0
    assert "DITREE_KERNELS='fortran'" in out.stderr and "auto, c, numba" in out.stderr


@needs_c
def test_a_stale_build_falls_back_to_numba_with_a_warning(monkeypatch):
    monkeypatch.setattr(kernels, "_source_hash", lambda: "0" * 16)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        impl, name = kernels._load("auto")
    assert name == "numba" and impl is N
    assert any("changed since its module was built" in str(w.message) for w in caught)
    with pytest.raises(ImportError, match="DITREE_KERNELS=c: .*changed since"):
        kernels._load("c")


def test_the_built_module_matches_its_source():
    """Where the C kernels must be there (CI sets DITREE_REQUIRE_C_KERNELS=1: its machine has a
    compiler), a failed or stale build is a failure, not a skip of every C test."""
    if C is None:
        if os.environ.get("DITREE_REQUIRE_C_KERNELS") == "1":
            pytest.fail(f"DITREE_REQUIRE_C_KERNELS=1 but the C kernels cannot be used: {C_MISSING}")
        pytest.skip(f"not built: {C_MISSING}")
    assert C.SOURCE_HASH == kernels._source_hash()


def test_a_car_plan_runs_on_the_numba_fallback():
    """Where the C kernels are missing, everything runs on numba (and scipy's KD-tree): a DiTree
    plan on a validation maze, its path valid by the same checks."""
    code = ("import sys\n"
            "from ditree_envs import kernels\n"
            "from benchmarks.trials import make_problem\n"
            "from ditree_envs.scenarios import get_scenario\n"
            "from planners.base import make_planner, prepare_planner\n"
            "import planners.nn\n"
            "p = make_problem('car', get_scenario('ValSmall', 'car'), 0)\n"
            "pl = make_planner('ditree')\n"
            "prepare_planner(pl, p)\n"
            "r = pl.plan(p, 30.0, 0)\n"
            "s = p.robot.propagate(p.start[None], r.actions[None])[0]\n"
            "ok = r.success and not p.robot.in_collision(p.maze, s).any()\n"
            "print(kernels.BACKEND, planners.nn.KDTree.__name__, 'numba' in sys.modules, ok)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "DITREE_KERNELS": "numba", "PYTHONWARNINGS": "ignore"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["numba", "ScipyKDTree", "True", "True"]


def test_a_missing_build_falls_back_to_numba_with_a_warning_that_says_how_to_build(monkeypatch):
    import ditree_envs

    monkeypatch.setitem(sys.modules, "ditree_envs._ckernels", None)  # makes the import fail
    monkeypatch.delattr(ditree_envs, "_ckernels", raising=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        impl, name = kernels._load("auto")
    assert name == "numba" and impl is N
    assert any("not built" in str(w.message) and "pip install -e ." in str(w.message) for w in caught)
    with pytest.raises(ImportError, match="DITREE_KERNELS=c: the C kernels are not built"):
        kernels._load("c")
