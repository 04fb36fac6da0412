"""The compiled kernels every robot's hot path runs: disc-against-grid collision and propagation.

Two backends with the same functions and the same results (the tests compare them bit for bit):

* ``c``: the extension ``ditree_envs._ckernels``, built from ``_ckernels.c`` by ``pip install``
  (setup.py). Importing it costs about a millisecond, so a fresh process (a benchmark trial, a
  user's script) pays no JIT start-up; this is the default wherever it was built.
* ``numba``: ``_numba_kernels.py``, used where the extension was not built (no C compiler at
  install time) or is stale (its source changed since the build), with a warning, or when asked
  for. numba's import and first dispatch cost 0.3-0.5 s per process (docs/speed.md, section 6).

``DITREE_KERNELS=c|numba|auto`` (default ``auto``: C if built and current, else numba) chooses;
``c`` raises if the extension cannot be used. :data:`BACKEND` says which one runs.

The functions take C-contiguous arrays of the documented dtypes; the robots' Python wrappers
(``collision.DiscChecker``, ``car.dynamics.propagate``, ...) check and convert their inputs.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

_CHOICES = ("auto", "c", "numba")


def _source_hash() -> str | None:
    src = Path(__file__).with_name("_ckernels.c")
    if not src.exists():  # an installed wheel carries the built module, not its source
        return None
    import hashlib
    return hashlib.sha256(src.read_bytes()).hexdigest()[:16]


def _load(choice: str):
    if choice not in _CHOICES:
        raise ValueError(f"DITREE_KERNELS={choice!r}: expected one of {', '.join(_CHOICES)}")
    if choice != "numba":
        why = None
        try:
            from . import _ckernels
        except ImportError as exc:
            why = (f"the C kernels are not built ({exc}); rebuild them with `pip install -e .` on a "
                   "machine with a C compiler")
        else:
            expected = _source_hash()
            if expected is not None and _ckernels.SOURCE_HASH != expected:
                why = ("ditree_envs/_ckernels.c changed since its module was built; rebuild it with "
                       "`pip install -e .` (or `python setup.py build_ext --inplace`)")
            else:
                return _ckernels, "c"
        if choice == "c":
            raise ImportError(f"DITREE_KERNELS=c: {why}")
        warnings.warn(f"{why}; using the numba kernels (slower to start)", RuntimeWarning, stacklevel=3)
    from . import _numba_kernels
    return _numba_kernels, "numba"


_impl, BACKEND = _load(os.environ.get("DITREE_KERNELS", "auto").strip().lower() or "auto")

#: ``disc_hit(x, y, code, w, h, xc, yc, inv_s, rr) -> bool``: one disc (collision.py's test).
disc_hit = _impl.disc_hit
#: ``discs_hit(xs[n], ys[n], code, w, h, xc, yc, inv_s, rr, out[n] bool)``.
discs_hit = _impl.discs_hit
#: ``heading_pair_hits(states[n, cols], cols, offset, code, ..., out[n] bool)``: two discs at
#: ``+-offset`` along each state's heading (column 2), e.g. the car's footprint.
heading_pair_hits = _impl.heading_pair_hits
#: ``car_propagate(states[B, 6], actions[B, T, 2], model[18], B, T, out[B, T+1, 6])``.
car_propagate = _impl.car_propagate
#: ``car_step(x, y, psi, v, D, delta, u_D, u_delta, model[18]) -> 6-tuple``.
car_step = _impl.car_step
#: ``point_propagate(states[B, 4], actions[B, T, 2], model[4], B, T, out[B, T+1, 4])``.
point_propagate = _impl.point_propagate

#: The static KD-tree of ``planners/nn.py`` (C only: with numba, the index uses scipy's cKDTree):
#: ``kd_build(points[n, d], n, d, depth, perm[n], split_dim, split_val)``,
#: ``kd_nearest(points, n, d, depth, split_dim, split_val, live|None, order[n], queries[K, d], K,
#: rows[K], dists[K])`` (ties: least order) and ``kd_within(..., live|None, query[d], r, out[n]) -> count``.
kd_build = getattr(_impl, "kd_build", None)
kd_nearest = getattr(_impl, "kd_nearest", None)
kd_within = getattr(_impl, "kd_within", None)
#: ``grid_dijkstra(free[H*W] uint8, H, W, res, source, dist[H*W], pred[H*W] intp)``: shortest
#: 8-connected paths on a grid from ``source`` (C only: with numba, planners/guide.py uses scipy).
grid_dijkstra = getattr(_impl, "grid_dijkstra", None)


def load(choice: str):
    """The kernels of one backend as a module (``"c"`` or ``"numba"``), for tests and benchmarks
    that compare them; the functions above are those of :data:`BACKEND`."""
    return _load(choice)[0]
