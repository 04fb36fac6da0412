"""The incremental nearest-neighbour index agrees with brute force under inserts and removals."""

from __future__ import annotations

import numpy as np
import pytest

import planners.nn
from planners.nn import CompiledKDTree, NearestNeighbors, ScipyKDTree

TREES = [ScipyKDTree] + ([CompiledKDTree] if planners.nn.kernels.BACKEND == "c" else [])


@pytest.fixture(params=TREES, ids=lambda t: t.__name__)
def tree_class(request, monkeypatch):
    """Each index test runs once per KD-tree (the compiled one where the C kernels are built)."""
    monkeypatch.setattr(planners.nn, "KDTree", request.param)
    return request.param


def _brute_nearest(pts, alive, q):
    d = np.linalg.norm(pts[None, :, :] - q[:, None, :], axis=-1)
    d[:, ~alive] = np.inf
    return np.argmin(d, axis=1), np.min(d, axis=1)


@pytest.mark.parametrize("dim", [2, 4])
def test_nearest_matches_brute_force_during_incremental_inserts(dim, tree_class):
    rng = np.random.default_rng(dim)
    nn = NearestNeighbors(dim, min_buffer=16, max_buffer=64)
    pts = np.zeros((0, dim))
    for _ in range(60):
        new = rng.uniform(-5, 5, (int(rng.integers(1, 20)), dim))
        ids = nn.add(new)
        assert ids.tolist() == list(range(len(pts), len(pts) + len(new)))
        pts = np.vstack([pts, new])
        q = rng.uniform(-6, 6, (7, dim))
        i, d = nn.nearest(q)
        bi, bd = _brute_nearest(pts, np.ones(len(pts), bool), q)
        np.testing.assert_allclose(d, bd, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(i, bi)
    assert nn.rebuilds > 3  # the KD-tree was rebuilt several times, not once per insert
    assert nn.rebuilds < 60
    assert len(nn) == len(pts)


def test_newest_point_is_found_immediately(tree_class):
    nn = NearestNeighbors(2)
    nn.add(np.zeros((300, 2)) + 10.0)
    j = nn.add([0.0, 0.0])[0]
    i, d = nn.nearest(np.array([[0.1, 0.0]]))
    assert i[0] == j and d[0] == pytest.approx(0.1)


def test_removal_and_radius_queries_match_brute_force(tree_class):
    rng = np.random.default_rng(7)
    nn = NearestNeighbors(2, min_buffer=32, max_buffer=32)
    pts = rng.uniform(0, 10, (2000, 2))
    for chunk in np.array_split(pts, 40):
        nn.add(chunk)
    alive = np.ones(len(pts), bool)
    for _ in range(30):
        dead = rng.choice(len(pts), 40, replace=False)
        nn.remove(dead)
        alive[dead] = False
        q = rng.uniform(0, 10, (5, 2))
        i, d = nn.nearest(q)
        bi, bd = _brute_nearest(pts, alive, q)
        np.testing.assert_allclose(d, bd, atol=1e-12)
        np.testing.assert_array_equal(i, bi)
        r = float(rng.uniform(0.2, 1.5))
        got = np.sort(nn.within(q[0], r))
        many = nn.within_many(q, r)
        np.testing.assert_array_equal(np.sort(many[0]), got)
        assert len(many) == len(q)
        want = np.flatnonzero(alive & (np.linalg.norm(pts - q[0], axis=1) <= r))
        np.testing.assert_array_equal(got, want)
    assert len(nn) == int(alive.sum())
    assert not nn.alive(int(np.flatnonzero(~alive)[0]))


def test_empty_index_raises():
    with pytest.raises(ValueError):
        NearestNeighbors(2).nearest(np.zeros((1, 2)))


@pytest.mark.parametrize("n,dim", [(1, 3), (7, 2), (9, 2), (1000, 4), (3000, 6)])
def test_both_kd_trees_match_brute_force_with_masks_and_ties(n, dim, tree_class):
    """The static trees alone: rows map back through ``perm``; masked queries skip dead rows;
    coordinates on a coarse lattice make many exact ties on the split values."""
    rng = np.random.default_rng(n)
    pts = np.round(rng.uniform(-3, 3, (n, dim)) * 2) / 2
    tree = tree_class(pts)
    assert sorted(tree.perm.tolist()) == list(range(n))
    q = rng.uniform(-4, 4, (50, dim))
    rows, dist = tree.nearest(q, masked=False)
    bi, bd = _brute_nearest(pts, np.ones(n, bool), q)
    np.testing.assert_allclose(dist, bd, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pts[tree.perm[rows]] - q, axis=1), bd, atol=1e-12)
    if tree_class is CompiledKDTree:  # ties go to the lowest input index, as brute force's argmin
        np.testing.assert_array_equal(tree.perm[rows], bi)
    alive = rng.uniform(size=n) < 0.3
    tree.live[:] = alive[tree.perm]
    rows, dist = tree.nearest(q, masked=True)
    if alive.any():
        bi, bd = _brute_nearest(pts, alive, q)
        np.testing.assert_allclose(dist, bd, rtol=0, atol=1e-12)
        assert alive[tree.perm[rows]].all()
        if tree_class is CompiledKDTree:
            np.testing.assert_array_equal(tree.perm[rows], bi)
    else:
        assert (rows == -1).all() and np.isinf(dist).all()
    for r in (0.0, 0.5, 1.0, 2.5):
        for k, got in enumerate(tree.within(q[:5], r, masked=True)):
            want = np.flatnonzero(alive & (np.linalg.norm(pts - q[k], axis=1) <= r))
            np.testing.assert_array_equal(np.sort(tree.perm[got]), want)
        exact = tree.within(pts[:1], 0.0, masked=False)[0]  # distance 0 is within radius 0
        assert 0 in tree.perm[exact]
