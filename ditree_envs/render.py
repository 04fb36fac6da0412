"""Top-down raster drawing of a maze, a robot footprint and a goal, with numpy alone (no GL).

Used by the envs' ``render_mode="rgb_array"`` (the car; the ant's GL-free view) and available to
plots. Pixel (0, 0) is the map's top-left (north-west) corner.
"""

from __future__ import annotations

import numpy as np

from .maze import Maze

WALL = np.array([60, 60, 70], dtype=np.uint8)
FREE = np.array([235, 235, 228], dtype=np.uint8)
GOAL = np.array([40, 170, 70], dtype=np.uint8)
ROBOT = np.array([200, 40, 40], dtype=np.uint8)


class TopDown:
    """Draws on an image of the maze at ``px_per_m`` pixels per metre."""

    def __init__(self, maze: Maze, px_per_m: float | None = None, max_px: int = 640):
        self.maze = maze
        h, w = maze.shape
        size_m = max(h, w) * maze.cell_size
        self.px_per_m = float(px_per_m) if px_per_m else max(2.0, max_px / size_m)
        per_cell = max(1, int(round(self.px_per_m * maze.cell_size)))
        self.px_per_m = per_cell / maze.cell_size
        grid = np.kron(maze.grid, np.ones((per_cell, per_cell), dtype=np.uint8))
        self.background = np.where(grid[..., None] == 1, WALL, FREE).astype(np.uint8)
        ys, xs = np.mgrid[0:grid.shape[0], 0:grid.shape[1]]
        xc, yc = maze.half_extent
        self._wx = (xs + 0.5) / self.px_per_m - xc   # world x of each pixel centre
        self._wy = yc - (ys + 0.5) / self.px_per_m   # world y

    def canvas(self) -> np.ndarray:
        return self.background.copy()

    def disc(self, img: np.ndarray, xy, radius: float, color, alpha: float = 1.0) -> None:
        m = (self._wx - xy[0]) ** 2 + (self._wy - xy[1]) ** 2 <= radius ** 2
        img[m] = (alpha * np.asarray(color) + (1 - alpha) * img[m]).astype(np.uint8)

    def box(self, img: np.ndarray, xy, heading: float, length: float, width: float, color) -> None:
        """A rectangle centred at ``xy``, ``length`` along the heading."""
        dx, dy = self._wx - xy[0], self._wy - xy[1]
        c, s = np.cos(heading), np.sin(heading)
        fwd = c * dx + s * dy
        left = -s * dx + c * dy
        img[(np.abs(fwd) <= length / 2) & (np.abs(left) <= width / 2)] = color

    def polyline(self, img: np.ndarray, xy: np.ndarray, color, width_m: float | None = None) -> None:
        """Marks pixels within ``width_m`` of the polyline's vertices (dense paths only)."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        r = width_m if width_m else 1.5 / self.px_per_m
        xc, yc = self.maze.half_extent
        cols = ((pts[:, 0] + xc) * self.px_per_m).astype(int)
        rows = ((yc - pts[:, 1]) * self.px_per_m).astype(int)
        k = max(1, int(np.ceil(r * self.px_per_m)))
        h, w = img.shape[:2]
        for dr in range(-k + 1, k):
            for dc in range(-k + 1, k):
                rr = np.clip(rows + dr, 0, h - 1)
                cc = np.clip(cols + dc, 0, w - 1)
                img[rr, cc] = color
