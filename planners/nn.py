"""An incremental nearest-neighbour index for tree planners.

Tree planners insert one node (or a few) per iteration and query after every insertion, so an
index that is rebuilt from scratch on each insertion costs O(n log n) per iteration (the
reference implementation's KD-tree did that, and lagged one node behind). :class:`NearestNeighbors`
keeps a static KD-tree over most points plus a small brute-force buffer of the newest ones, and
rebuilds the KD-tree only when the buffer has grown to a fraction of the tree (geometric
rebuilding), capped at ``max_buffer`` points so that the brute-force part of a query stays cheap.
Every point is findable immediately after :meth:`add`.

Points can be removed (SST deactivates dominated nodes); removal is lazy: the point is masked out
and the KD-tree is rebuilt once the removed points are a large fraction of it.

The KD-tree is the C kernels' (``ditree_envs/_ckernels.c``, :class:`CompiledKDTree`), which skips
removed points during the search; where those kernels are not built it is ``scipy.spatial.cKDTree``
(:class:`ScipyKDTree`, which widens a k-nearest query past removed points). Both return the same
neighbours up to ties: of points at exactly the same distance the compiled tree returns the lowest
id, as the brute-force buffer does, scipy's whichever its traversal meets first. The compiled one
keeps scipy (0.1-0.5 s to import) out of a fresh process.

Queries are batched (``queries[K, d]``), which DiTree uses to expand several nodes per policy call.
The metric is Euclidean in feature space; weight or embed coordinates (e.g. ``cos``/``sin`` of a
heading) before inserting to get another metric.
"""

from __future__ import annotations

import numpy as np

from ditree_envs import kernels

#: Points per leaf of the compiled KD-tree (at most).
LEAF_SIZE = 8


class CompiledKDTree:
    """A static KD-tree over ``points[n, d]`` on the C kernels; rows are the points in the order
    :attr:`perm` gives (row ``i`` is input point ``perm[i]``), and :attr:`live` masks rows out."""

    def __init__(self, points: np.ndarray):
        pts = np.ascontiguousarray(points, dtype=np.float64)
        n, d = pts.shape
        self.n, self.d = n, d
        self.depth = int(np.ceil(np.log2(n / LEAF_SIZE))) if n > LEAF_SIZE else 0
        m = 1 << (self.depth + 1)
        self.perm = np.empty(n, dtype=np.intp)
        self._sdim = np.zeros(m, dtype=np.int32)
        self._sval = np.zeros(m)
        kernels.kd_build(pts, n, d, self.depth, self.perm, self._sdim, self._sval)
        self._pts = np.ascontiguousarray(pts[self.perm])
        self.live = np.ones(n, dtype=np.bool_)
        self._out = np.empty(n, dtype=np.intp)
        self._args = (self._pts, n, d, self.depth, self._sdim, self._sval)

    def nearest(self, q: np.ndarray, masked: bool) -> tuple[np.ndarray, np.ndarray]:
        """The nearest (live, if ``masked``) row to each of ``q[K, d]`` and its distance; row -1
        and ``inf`` where no row is live. Of rows at the same distance, the one of the lowest input
        index wins (brute force's ``argmin`` rule, so the whole index returns the lowest id)."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        rows = np.empty(len(q), dtype=np.intp)
        dist = np.empty(len(q))
        kernels.kd_nearest(*self._args, self.live if masked else None, self.perm, q, len(q), rows, dist)
        return rows, dist

    def within(self, q: np.ndarray, radius: float, masked: bool) -> list[np.ndarray]:
        """Per query of ``q[K, d]``, the (live, if ``masked``) rows within ``radius``."""
        q = np.ascontiguousarray(q, dtype=np.float64)
        live = self.live if masked else None
        out = []
        for k in range(len(q)):
            count = kernels.kd_within(*self._args, live, q[k], float(radius), self._out)
            out.append(self._out[:count].copy())
        return out


class ScipyKDTree:
    """:class:`CompiledKDTree`'s interface on ``scipy.spatial.cKDTree`` (where the C kernels are not
    built): rows are the input order, and a masked nearest query widens a k-nearest search until it
    meets a live row."""

    def __init__(self, points: np.ndarray):
        from scipy.spatial import cKDTree  # imported on first use: see the module docstring

        self._tree = cKDTree(points)
        self.n = len(points)
        self.perm = np.arange(self.n)
        self.live = np.ones(self.n, dtype=np.bool_)

    def nearest(self, q: np.ndarray, masked: bool) -> tuple[np.ndarray, np.ndarray]:
        if not masked:
            d, r = self._tree.query(q, k=1)
            return np.asarray(r, dtype=np.intp), np.asarray(d)
        n = self.n
        k = min(n, 8)
        out_d = np.full(len(q), np.inf)
        out_r = np.full(len(q), -1, dtype=np.intp)
        todo = np.arange(len(q))
        while len(todo):
            d, r = self._tree.query(q[todo], k=k)
            d = d.reshape(len(todo), k)
            r = r.reshape(len(todo), k)
            live = (r < n) & self.live[np.minimum(r, n - 1)]
            found = live.any(axis=1)
            j = np.argmax(live, axis=1)
            rows = np.flatnonzero(found)
            out_d[todo[rows]] = d[rows, j[rows]]
            out_r[todo[rows]] = r[rows, j[rows]]
            if k >= n:
                break
            todo = todo[~found]
            k = min(n, 4 * k)
        return out_r, out_d

    def within(self, q: np.ndarray, radius: float, masked: bool) -> list[np.ndarray]:
        out = []
        for r in self._tree.query_ball_point(q, radius):
            r = np.asarray(r, dtype=np.intp)
            out.append(r[self.live[r]] if masked else r)
        return out


#: The KD-tree the index uses: the compiled one wherever the C kernels run.
KDTree = CompiledKDTree if kernels.BACKEND == "c" else ScipyKDTree


class NearestNeighbors:
    """Euclidean nearest-neighbour index with cheap inserts, lazy removal and batched queries.

    Args:
        dim: feature dimension.
        rebuild_ratio: rebuild the KD-tree when the brute-force buffer holds more than this
            fraction of the points in the tree (smaller = faster queries, more rebuilds).
        min_buffer: the buffer may always hold this many points before a rebuild.
        max_buffer: ... and never more than this many (bounds the brute-force cost of a query).
    """

    def __init__(self, dim: int, rebuild_ratio: float = 0.25, min_buffer: int = 256,
                 max_buffer: int = 4096):
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        self.dim = int(dim)
        self.rebuild_ratio = float(rebuild_ratio)
        self.min_buffer = int(min_buffer)
        self.max_buffer = max(int(max_buffer), self.min_buffer)
        self._pts = np.empty((1024, self.dim))
        self._alive = np.zeros(1024, dtype=bool)
        self._n = 0                 # points ever added (ids are 0.._n-1)
        self._n_alive = 0
        self._tree: CompiledKDTree | ScipyKDTree | None = None
        self._tree_ids = np.zeros(0, dtype=np.intp)  # KD-tree row -> point id
        self._row = np.full(1024, -1, dtype=np.intp)  # point id -> KD-tree row (-1: not in it)
        self._tree_dead = 0         # removed points still inside the KD-tree
        self._buf_dead = 0          # removed points still inside the buffer
        self._buf_start = 0         # ids >= _buf_start are in the buffer
        self.rebuilds = 0

    # --- updates --------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._n_alive

    def add(self, points: np.ndarray) -> np.ndarray:
        """Insert ``points[k, d]`` (or one ``[d]`` point); returns their ids (consecutive)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, self.dim)
        k = len(p)
        if self._n + k > len(self._pts):
            cap = max(2 * len(self._pts), self._n + k)
            pts = np.empty((cap, self.dim))
            pts[:self._n] = self._pts[:self._n]
            alive = np.zeros(cap, dtype=bool)
            alive[:self._n] = self._alive[:self._n]
            row = np.full(cap, -1, dtype=np.intp)
            row[:self._n] = self._row[:self._n]
            self._pts, self._alive, self._row = pts, alive, row
        ids = np.arange(self._n, self._n + k)
        self._pts[self._n:self._n + k] = p
        self._alive[self._n:self._n + k] = True
        self._n += k
        self._n_alive += k
        limit = min(self.max_buffer, max(self.min_buffer, self.rebuild_ratio * len(self._tree_ids)))
        if self._n - self._buf_start > limit:
            self._rebuild()
        return ids

    def remove(self, ids) -> None:
        """Remove points by id (already removed ids are ignored)."""
        ids = np.atleast_1d(np.asarray(ids, dtype=np.intp))
        ids = ids[self._alive[ids]]
        if len(ids) == 0:
            return
        self._alive[ids] = False
        self._n_alive -= len(ids)
        tree_ids = ids[ids < self._buf_start]
        in_tree = len(tree_ids)
        if in_tree:
            self._tree.live[self._row[tree_ids]] = False
        self._tree_dead += in_tree
        self._buf_dead += len(ids) - in_tree
        if self._tree_dead > 0.5 * len(self._tree_ids):
            self._rebuild()

    def point(self, i: int) -> np.ndarray:
        return self._pts[i]

    def alive(self, i: int) -> bool:
        return bool(self._alive[i])

    def alive_mask(self) -> np.ndarray:
        """Whether each id ever added is still in the index, ``[len(ids)]`` (a read-only view)."""
        view = self._alive[:self._n]
        view.flags.writeable = False
        return view

    def _rebuild(self) -> None:
        ids = np.flatnonzero(self._alive[:self._n])
        self._row[:self._n] = -1
        if len(ids):
            self._tree = KDTree(self._pts[ids])
            self._tree_ids = ids[self._tree.perm]
            self._row[self._tree_ids] = np.arange(len(ids))
        else:
            self._tree = None
            self._tree_ids = ids
        self._tree_dead = 0
        self._buf_dead = 0
        self._buf_start = self._n
        self.rebuilds += 1

    # --- queries --------------------------------------------------------------------------
    def nearest(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nearest live point to each of ``queries[K, d]``: ``(ids[K], distances[K])``."""
        q = np.asarray(queries, dtype=np.float64).reshape(-1, self.dim)
        if self._n_alive == 0:
            raise ValueError("nearest() on an empty index")
        if self._tree is None:
            best_d, best_i = None, None
        else:
            r, best_d = self._tree.nearest(q, masked=self._tree_dead > 0)
            best_i = np.where(r >= 0, self._tree_ids[np.maximum(r, 0)], -1)
        lo, hi = self._buf_start, self._n
        if hi > lo:
            diff = q[:, None, :] - self._pts[None, lo:hi, :]
            d2 = np.einsum("kbd,kbd->kb", diff, diff)
            if self._buf_dead:
                d2[:, ~self._alive[lo:hi]] = np.inf
            j = np.argmin(d2, axis=1)
            bd = np.sqrt(d2[np.arange(len(q)), j])
            if best_d is None:
                return j + lo, bd
            closer = bd < best_d
            return np.where(closer, j + lo, best_i), np.where(closer, bd, best_d)
        return best_i, best_d

    def within(self, query: np.ndarray, radius: float) -> np.ndarray:
        """Ids of the live points within ``radius`` of one ``query[d]`` (unordered)."""
        return self.within_many(np.asarray(query, dtype=np.float64).reshape(1, self.dim), radius)[0]

    def within_many(self, queries: np.ndarray, radius: float) -> list[np.ndarray]:
        """For each of ``queries[K, d]``, the ids of the live points within ``radius``."""
        q = np.asarray(queries, dtype=np.float64).reshape(-1, self.dim)
        K = len(q)
        parts: list[list[np.ndarray]] = [[] for _ in range(K)]
        if self._tree is not None:
            for k, r in enumerate(self._tree.within(q, radius, masked=self._tree_dead > 0)):
                if len(r):
                    parts[k].append(self._tree_ids[r])
        bi = np.arange(self._buf_start, self._n)
        bi = bi[self._alive[bi]]
        if len(bi):
            diff = q[:, None, :] - self._pts[bi][None, :, :]
            inside = np.einsum("kbd,kbd->kb", diff, diff) <= radius * radius
            for k in np.flatnonzero(inside.any(axis=1)):
                parts[k].append(bi[inside[k]])
        empty = np.zeros(0, dtype=np.intp)
        return [np.concatenate(p) if len(p) > 1 else (p[0] if p else empty) for p in parts]
