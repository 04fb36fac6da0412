"""Exact disc-against-grid collision, batched; the one collision test every robot uses.

A disc of radius ``r < s/2`` centred in cell (row, col) can only touch that cell, its four side
neighbours and its four diagonal neighbours. It hits a side neighbour exactly when its centre is
closer than ``r`` to the shared side, and a diagonal neighbour exactly when its centre is closer
than ``r`` to the shared corner. A centre outside the map is a collision, and so is anything that
touches the area outside the map. Touching (distance exactly ``r``) is not a collision.

Each cell's 3 x 3 neighbourhood is precomputed as a 9-bit code, so one look-up per disc suffices.
The test runs compiled (:mod:`ditree_envs.kernels`: C, or numba where C was not built);
:meth:`DiscChecker.collides_numpy` is its readable numpy reference.
"""

from __future__ import annotations

import numpy as np

from . import kernels
from .maze import Maze

# bit layout of the neighbourhood code: (dr, dc) -> bit
_BITS = {(-1, -1): 0, (-1, 0): 1, (-1, 1): 2, (0, -1): 3, (0, 0): 4, (0, 1): 5,
         (1, -1): 6, (1, 0): 7, (1, 1): 8}


class DiscChecker:
    """Batched exact test of discs of one radius against a maze."""

    def __init__(self, maze: Maze, radius: float):
        if not 0.0 <= radius < maze.cell_size / 2.0:
            raise ValueError(f"disc radius {radius} must be in [0, cell_size/2 = {maze.cell_size / 2})")
        self.maze = maze
        self.radius = float(radius)
        h, w = maze.shape
        padded = np.ones((h + 2, w + 2), dtype=np.uint16)
        padded[1:-1, 1:-1] = maze.grid
        code = np.zeros((h, w), dtype=np.uint16)
        for (dr, dc), bit in _BITS.items():
            code |= padded[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] << bit
        self._code = code.ravel()
        self._w = w
        self._h = h
        self._inv_s = 1.0 / maze.cell_size
        self._rr = self.radius * self._inv_s  # radius in cell units
        xc, yc = maze.half_extent
        self._xc = xc
        self._yc = yc

    @property
    def kernel_args(self) -> tuple:
        """Arguments after (x, y) of :func:`ditree_envs.kernels.disc_hit` and its batched forms."""
        return (self._code, self._w, self._h, self._xc, self._yc, self._inv_s, self._rr)

    def collides(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where the disc centred at ``(x, y)`` touches a wall or the outside; any shape."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        out = np.empty(x.shape, dtype=np.bool_)
        kernels.discs_hit(np.ascontiguousarray(x).ravel(), np.ascontiguousarray(y).ravel(),
                          *self.kernel_args, out.reshape(-1))
        return out

    def collides_numpy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The same test vectorised with numpy (the readable reference for :meth:`collides`)."""
        u = (np.asarray(x, dtype=np.float64) + self._xc) * self._inv_s   # column coordinate
        w = (self._yc - np.asarray(y, dtype=np.float64)) * self._inv_s   # row coordinate
        c = np.floor(u)
        r = np.floor(w)
        # written so that NaN counts as outside (every comparison with NaN is False)
        outside = ~((c >= 0) & (c < self._w) & (r >= 0) & (r < self._h))
        ci = np.fmax(np.fmin(c, self._w - 1), 0).astype(np.intp)  # fmin/fmax drop NaN
        ri = np.fmax(np.fmin(r, self._h - 1), 0).astype(np.intp)
        code = self._code[ri * self._w + ci]
        fx = u - c  # position inside the cell, in [0, 1)
        fy = w - r
        rr = self._rr
        lo_x = fx < rr
        hi_x = (1.0 - fx) < rr
        lo_y = fy < rr
        hi_y = (1.0 - fy) < rr
        hit = (code & (1 << 4)) != 0
        hit |= lo_x & ((code & (1 << 3)) != 0)
        hit |= hi_x & ((code & (1 << 5)) != 0)
        hit |= lo_y & ((code & (1 << 1)) != 0)
        hit |= hi_y & ((code & (1 << 7)) != 0)
        # corners: only possible when both side conditions hold
        rr2 = rr * rr
        fx2 = fx * fx
        fy2 = fy * fy
        gx2 = (1.0 - fx) ** 2
        gy2 = (1.0 - fy) ** 2
        hit |= lo_x & lo_y & (fx2 + fy2 < rr2) & ((code & (1 << 0)) != 0)
        hit |= hi_x & lo_y & (gx2 + fy2 < rr2) & ((code & (1 << 2)) != 0)
        hit |= lo_x & hi_y & (fx2 + gy2 < rr2) & ((code & (1 << 6)) != 0)
        hit |= hi_x & hi_y & (gx2 + gy2 < rr2) & ((code & (1 << 8)) != 0)
        return hit | outside

    def collides_point(self, x: float, y: float) -> bool:
        """Scalar version for per-state callbacks; same result as :meth:`collides`."""
        return bool(kernels.disc_hit(float(x), float(y), *self.kernel_args))

    def clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance from the disc centre(s) to the nearest wall or map edge, minus the radius.

        Exact for the 3 x 3 neighbourhood; walls farther than one cell are reported at least
        ``cell_size - radius`` away (enough for path-quality statistics).
        """
        u = (np.asarray(x, dtype=np.float64) + self._xc) * self._inv_s
        w = (self._yc - np.asarray(y, dtype=np.float64)) * self._inv_s
        c = np.floor(u)
        r = np.floor(w)
        ci = np.fmax(np.fmin(c, self._w - 1), 0).astype(np.intp)
        ri = np.fmax(np.fmin(r, self._h - 1), 0).astype(np.intp)
        code = self._code[ri * self._w + ci]
        fx = np.clip(u - c, 0.0, 1.0)
        fy = np.clip(w - r, 0.0, 1.0)
        far = np.full(np.shape(fx), 1.0)
        d = far.copy()
        for (dr, dc), bit in _BITS.items():
            if (dr, dc) == (0, 0):
                continue
            ddx = np.where(dc < 0, fx, 1.0 - fx) if dc else 0.0
            ddy = np.where(dr < 0, fy, 1.0 - fy) if dr else 0.0
            dist = np.hypot(ddx, ddy)
            d = np.where((code >> bit) & 1, np.minimum(d, dist), d)
        d = np.where(code & 16, 0.0, d)
        outside = ~((c >= 0) & (c < self._w) & (r >= 0) & (r < self._h))
        return np.where(outside, 0.0, d * self.maze.cell_size - self.radius)
