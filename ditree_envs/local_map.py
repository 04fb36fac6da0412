"""The local occupancy crop that conditions the learned sampler (batched over robot states).

Sample (i, j) of an N x N crop sits at robot-frame point (forward = xs[j], left = xs[i]) with
``xs`` evenly spaced from ``-L/2 + scale/2`` to ``L/2 - scale/2`` and ``L = N * scale``; the row
index follows the robot's left axis and the column index its forward axis. The crop is rotated
by the heading for the car; the ant's is world-aligned, or turned with its yaw for its policy.
Points are mapped to the cell that contains them (no interpolation); points outside the map read
the nearest border cell, which is a wall on every valid map. Values are 0 (free) and 1 (wall).
"""

from __future__ import annotations

import numpy as np

from .maze import Maze


def to_heading_frame(vec: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """World-frame planar vectors ``vec[..., 2]`` in the frame of ``heading[...]`` [rad]:
    ``(forward, left)``, i.e. rotated by ``-heading``."""
    v = np.asarray(vec, dtype=np.float64)
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


class LocalMapSampler:
    """Precomputed sample offsets for N x N crops at ``scale`` metres per sample."""

    def __init__(self, maze: Maze, size: int, scale: float):
        if size <= 0 or scale <= 0:
            raise ValueError(f"local map size and scale must be positive, got {size}, {scale}")
        self.maze = maze
        self.size = int(size)
        self.scale = float(scale)
        L = size * scale
        xs = np.linspace(-L / 2 + scale / 2, L / 2 - scale / 2, size)
        left, fwd = np.meshgrid(xs, xs, indexing="ij")  # [i, j]: left = xs[i], forward = xs[j]
        self._fwd = fwd.ravel()
        self._left = left.ravel()

    def __call__(self, xy: np.ndarray, heading: np.ndarray | None = None) -> np.ndarray:
        """Crops for positions ``xy[B, 2]`` (and headings ``[B]``, None = world-aligned) -> [B, N, N]."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        B = xy.shape[0]
        if heading is None:
            px = xy[:, :1] + self._fwd[None, :]
            py = xy[:, 1:2] + self._left[None, :]
        else:
            h = np.asarray(heading, dtype=np.float64).reshape(B, 1)
            c, s = np.cos(h), np.sin(h)
            px = xy[:, :1] + c * self._fwd - s * self._left
            py = xy[:, 1:2] + s * self._fwd + c * self._left
        m = self.maze
        xc, yc = m.half_extent
        hh, ww = m.shape
        r = np.clip(np.floor((yc - py) / m.cell_size), 0, hh - 1).astype(np.intp)
        cc = np.clip(np.floor((px + xc) / m.cell_size), 0, ww - 1).astype(np.intp)
        return m.grid[r, cc].reshape(B, self.size, self.size).astype(np.float32)
