"""Occupancy-grid mazes: loading, cell <-> world conversion and batched occupancy queries.

Conventions (shared by every robot): row 0 is the top (north) row, the world origin is the
centre of the map, x grows with the column index and y grows as the row index gets smaller.
A cell is ``s`` metres wide (1 m for the car, 4 m for the ant).
"""

from __future__ import annotations

import csv
import io
import os
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Union

import numpy as np

MapLike = Union[str, os.PathLike, Sequence[Sequence[int]], np.ndarray]


class MapError(ValueError):
    """A map, a start or a goal that cannot be used (malformed grid, cell in a wall, ...)."""


def _maps_dir() -> Path:
    return Path(str(resources.files("ditree_envs") / "assets" / "maps"))


def builtin_map_names() -> list[str]:
    """Names of the maps that ship with the package (file stems)."""
    return sorted(p.stem for p in _maps_dir().glob("*.csv"))


def read_text_file(path: Path, what: str) -> str:
    """The text of a UTF-8 CSV file; a binary file (NUL bytes, not UTF-8) is a MapError naming the
    file and the line, and never quoting what is in it."""
    data = path.read_bytes()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        bad, why = exc.start, "not UTF-8"
    else:
        bad, why = data.find(b"\0"), "a NUL byte"
        if bad < 0:
            return text
    line = data.count(b"\n", 0, bad) + 1
    raise MapError(f"{what} {path}, line {line}: not a text CSV file (byte {bad} is {why})")


def read_csv_rows(path: Path, what: str) -> list[list[str]]:
    """The rows of a text CSV file (see :func:`read_text_file`)."""
    reader = csv.reader(io.StringIO(read_text_file(path, what), newline=""))
    try:
        return list(reader)
    except csv.Error as exc:
        raise MapError(f"{what} {path}, line {reader.line_num}: {exc}") from None


def builtin_map_path(name: str) -> Path:
    """The file of a built-in map; a name that is not one is a MapError listing them."""
    if name not in builtin_map_names():
        raise MapError(f"{name!r} is not a built-in map; built-in maps: {', '.join(builtin_map_names())}")
    return _maps_dir() / f"{name}.csv"


def _read_csv_grid(path: Path) -> list[list[str]]:
    if not path.is_file():
        raise MapError(f"map file not found: {path}")
    rows = read_csv_rows(path, "map file")
    rows = [[v.strip() for v in row] for row in rows if any(v.strip() for v in row)]
    if not rows:
        raise MapError(f"map file {path} is empty")
    return rows


def _cell_value(v) -> int | None:
    """0 or 1 for a cell entry that means free or wall ("0", 1, 1.0, True), else None."""
    try:
        f = float(v.strip() if isinstance(v, str) else v)
    except (TypeError, ValueError):
        return None
    return int(f) if f in (0.0, 1.0) else None


def parse_grid(source: MapLike, name: str = "<map>") -> np.ndarray:
    """Turn a CSV path, a built-in map name or a list of lists into a validated 0/1 grid.

    Raises:
        MapError: ragged rows, values other than 0/1, fewer than 3 rows or columns, or a border
            that is not closed by walls.
    """
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if not path.exists() and str(source) in builtin_map_names():
            path = _maps_dir() / f"{source}.csv"
        rows: list = _read_csv_grid(path)
        name = str(source)
    else:
        rows = [list(r) for r in np.asarray(source, dtype=object).tolist()] if isinstance(
            source, np.ndarray) else [list(r) for r in source]
    if len(rows) == 0:
        raise MapError(f"{name}: the map has no rows")
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        bad = next(i for i, r in enumerate(rows) if len(r) != len(rows[0]))
        raise MapError(
            f"{name}: ragged rows: row 0 has {len(rows[0])} values but row {bad} has {len(rows[bad])}")
    grid = np.empty((len(rows), len(rows[0])), dtype=np.uint8)
    for i, row in enumerate(rows):
        for j, v in enumerate(row):
            iv = _cell_value(v)
            if iv is None:
                raise MapError(f"{name}: the value at row {i}, column {j} is not a map cell; only 0 "
                               f"(free) and 1 (wall)")
            grid[i, j] = iv
    h, w = grid.shape
    if h < 3 or w < 3:
        raise MapError(f"{name}: a map needs at least 3 rows and 3 columns, got {h}x{w}")
    border = np.concatenate([grid[0], grid[-1], grid[:, 0], grid[:, -1]])
    if not border.all():
        for (r, c) in [(0, j) for j in range(w)] + [(h - 1, j) for j in range(w)] + \
                [(i, 0) for i in range(h)] + [(i, w - 1) for i in range(h)]:
            if grid[r, c] == 0:
                raise MapError(f"{name}: open border: cell ({r}, {c}) is free; the border must be walls")
    return grid


def _cell_index(v) -> int:
    """A row or column index: an int, or a float with no fractional part (1.7 is an error, not 1)."""
    if isinstance(v, (bool, np.bool_, str, bytes)):
        raise TypeError(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    f = float(v)
    if not f.is_integer():  # also NaN and inf
        raise ValueError(v)
    return int(f)


@dataclass(frozen=True, eq=False)
class Maze:
    """An H x W occupancy grid with cells of ``cell_size`` metres, centred on the world origin.

    Attributes:
        grid: uint8 array, 1 = wall, 0 = free; row 0 is the top (north) row.
        cell_size: metres per cell.
        name: a label used in errors, plots and results.
    """

    grid: np.ndarray
    cell_size: float = 1.0
    name: str = "<map>"
    _padded: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        g = np.ascontiguousarray(self.grid, dtype=np.uint8)
        g.setflags(write=False)
        object.__setattr__(self, "grid", g)
        # One ring of walls around the grid so that neighbour look-ups never go out of bounds;
        # everything outside the map counts as wall.
        padded = np.ones((g.shape[0] + 2, g.shape[1] + 2), dtype=bool)
        padded[1:-1, 1:-1] = g.astype(bool)
        padded.setflags(write=False)
        object.__setattr__(self, "_padded", padded)

    @classmethod
    def load(cls, source: MapLike, cell_size: float = 1.0, name: str | None = None) -> Maze:
        """Load a map from a CSV path, a built-in map name (``"boxes"``) or a list of lists."""
        if name is None:
            name = Path(str(source)).stem if isinstance(source, (str, os.PathLike)) else "<custom>"
        return cls(parse_grid(source, name=name), float(cell_size), name)

    # --- geometry -------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape  # type: ignore[return-value]

    @property
    def half_extent(self) -> tuple[float, float]:
        """(xc, yc): half the map's width and height in metres."""
        h, w = self.grid.shape
        return w * self.cell_size / 2.0, h * self.cell_size / 2.0

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the whole map rectangle in metres."""
        xc, yc = self.half_extent
        return -xc, xc, -yc, yc

    def cell_to_world(self, cell) -> np.ndarray:
        """Centre of cell(s) ``(row, col)`` as world ``(x, y)``; works on [..., 2] arrays."""
        rc = np.asarray(cell, dtype=float)
        xc, yc = self.half_extent
        x = (rc[..., 1] + 0.5) * self.cell_size - xc
        y = yc - (rc[..., 0] + 0.5) * self.cell_size
        return np.stack([x, y], axis=-1)

    def world_to_cell(self, xy) -> np.ndarray:
        """Cell ``(row, col)`` (int, may lie outside the grid) containing world point(s) ``(x, y)``."""
        p = np.asarray(xy, dtype=float)
        xc, yc = self.half_extent
        r = np.floor((yc - p[..., 1]) / self.cell_size)
        c = np.floor((p[..., 0] + xc) / self.cell_size)
        return np.stack([r, c], axis=-1).astype(np.int64)

    # --- occupancy ------------------------------------------------------------------------
    def in_bounds(self, xy) -> np.ndarray:
        p = np.asarray(xy, dtype=float)
        xmin, xmax, ymin, ymax = self.bounds
        return (p[..., 0] >= xmin) & (p[..., 0] < xmax) & (p[..., 1] > ymin) & (p[..., 1] <= ymax)

    def occupied(self, xy) -> np.ndarray:
        """True where world point(s) lie in a wall cell or outside the map; batched over [..., 2]."""
        rc = self.world_to_cell(xy)
        r = np.clip(rc[..., 0] + 1, 0, self._padded.shape[0] - 1)
        c = np.clip(rc[..., 1] + 1, 0, self._padded.shape[1] - 1)
        return self._padded[r, c] | ~self.in_bounds(xy)

    def cell_free(self, cell) -> bool:
        r, c = int(cell[0]), int(cell[1])
        h, w = self.grid.shape
        return 0 <= r < h and 0 <= c < w and self.grid[r, c] == 0

    def check_free_cell(self, cell, what: str) -> tuple[int, int]:
        """Validate a ``(row, col)`` for a start or goal; raise MapError naming the problem."""
        try:
            r, c = (_cell_index(v) for v in cell)
        except (TypeError, ValueError, OverflowError):
            raise MapError(f"{what} cell must be a (row, col) pair of whole numbers, got {cell!r}") from None
        h, w = self.grid.shape
        if not (0 <= r < h and 0 <= c < w):
            raise MapError(f"{what} cell ({r}, {c}) is outside the {h}x{w} map {self.name!r}")
        if self.grid[r, c]:
            raise MapError(f"{what} cell ({r}, {c}) is in a wall of map {self.name!r}")
        return r, c

    def free_cells(self) -> np.ndarray:
        """All free cells as an [N, 2] array of (row, col)."""
        return np.argwhere(self.grid == 0)

    def scaled(self, cell_size: float) -> Maze:
        """The same grid with another cell size (the ant uses 4 m cells)."""
        return Maze(self.grid, float(cell_size), self.name)

    def cell_distances(self, goal_cell) -> np.ndarray:
        """Breadth-first 4-connected distance (in cells) from every free cell to ``goal_cell``.

        Walls and unreachable cells get ``inf``. Used by experts, samplers and heuristics.
        """
        h, w = self.grid.shape
        dist = np.full((h, w), np.inf)
        gr, gc = self.check_free_cell(goal_cell, "goal")
        dist[gr, gc] = 0.0
        queue = deque([(gr, gc)])
        while queue:
            r, c = queue.popleft()
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                nr, nc = r + dr, c + dc
                if 0 <= nr < h and 0 <= nc < w and self.grid[nr, nc] == 0 and dist[nr, nc] == np.inf:
                    dist[nr, nc] = dist[r, c] + 1.0
                    queue.append((nr, nc))
        return dist
