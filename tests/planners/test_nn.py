"""The incremental nearest-neighbour index agrees with brute force under inserts and removals."""

from __future__ import annotations

import numpy as np
import pytest

from planners.nn import NearestNeighbors


def _brute_nearest(pts, alive, q):
    d = np.linalg.norm(pts[None, :, :] - q[:, None, :], axis=-1)
    d[:, ~alive] = np.inf
    return np.argmin(d, axis=1), np.min(d, axis=1)


@pytest.mark.parametrize("dim", [2, 4])
def test_nearest_matches_brute_force_during_incremental_inserts(dim):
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


def test_newest_point_is_found_immediately():
    nn = NearestNeighbors(2)
    nn.add(np.zeros((300, 2)) + 10.0)
    j = nn.add([0.0, 0.0])[0]
    i, d = nn.nearest(np.array([[0.1, 0.0]]))
    assert i[0] == j and d[0] == pytest.approx(0.1)


def test_removal_and_radius_queries_match_brute_force():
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
