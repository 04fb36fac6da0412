"""Seeded generators of map families, and start/goal scenarios on them.

Families (:data:`FAMILIES`), each with a size and a ``density`` in [0, 1] whose meaning fits it:

- ``maze``: corridor mazes, corridors 1-3 cells wide; ``density`` is the share of dead ends
  kept (1 = a perfect maze, 0 = fully braided, loops everywhere).
- ``rooms``: rooms split off by walls, joined by doors 1-2 cells wide; ``density`` sets how
  small the rooms are.
- ``warehouse``: an open floor with a block of shelf rows and scattered boxes; ``density`` is
  the share of the floor that boxes and shelves cover.
- ``forest``: single-cell pillars, each interior cell one with probability ``density``.
- ``mixed``: the map split into two to four regions, each of another family.

Every map then goes through one repair (:func:`repair`): the border is closed, every pocket of
free cells big enough to matter is joined to the largest region through one opened wall cell,
and smaller pockets are filled, so a map has exactly one 4-connected free region. A map whose
region covers too little of it (a forest too dense) is an error, not a map.

Randomness comes only from ``numpy.random.Generator`` objects seeded from the caller's seed
(:func:`map_rng`), so the same seed gives the same maps in any process and on any platform
numpy supports; map ``i`` of a batch depends on ``(seed, i)`` alone, not on how many maps the
batch has.
"""

from __future__ import annotations

import csv
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from .maze import MapError, Maze

FAMILIES = ("maze", "rooms", "warehouse", "forest", "mixed")
#: The families ``mixed`` draws its regions from.
BASE_FAMILIES = FAMILIES[:-1]
#: Default (smallest, largest) side in cells when no size is given: the test maps' range.
DEFAULT_SIDES = (12, 31)
#: The smallest side each family can be drawn at (a 3 x 3 interior and its border).
MIN_SIDE = {"maze": 5, "rooms": 7, "warehouse": 6, "forest": 5, "mixed": 12}
#: Default density range per family, drawn uniformly when no density is given.
DEFAULT_DENSITY = {"maze": (0.3, 1.0), "rooms": (0.2, 0.8), "warehouse": (0.08, 0.25),
                   "forest": (0.08, 0.3), "mixed": (0.0, 1.0)}
#: A pocket of at least this many free cells is joined to the main region; a smaller one is filled.
MIN_POCKET = 4
#: The longest straight run of wall cells :func:`repair` opens to join a pocket.
MAX_TUNNEL = 4
#: The free region must cover at least this share of the interior, or the density is an error.
MIN_REGION_SHARE = 0.25
SCENARIO_COLUMNS = ["scenario_name", "maze_name", "start_row", "start_col", "start_deg", "goal_row",
                    "goal_col"]
_FIT_HEADINGS = np.arange(0.0, 360.0, 45.0)


#: Batch seeds by purpose, [low, high) each (docs/procedural.md, "Seeds"). A range serves its
#: purpose only: expert data for training comes from :data:`TRAINING_SEEDS`, never from a range
#: that chooses settings (the validation split) or reports (the OOD suites).
TRAINING_SEEDS = (100_000, 2**32)
RESERVED_SEEDS = {
    "examples, docs and tests": (0, 1_000),
    "the generated validation split (choosing settings and checkpoints)": (1_000, 10_000),
    "the OOD test suites": (10_000, 20_000),
    "the procedural envs": (2**32, 2**33),
}


class GenerationError(MapError):
    """A generator request that cannot give a usable map or scenario; the message names why."""


# --- parameters ---------------------------------------------------------------------------
def check_family(family: str) -> str:
    """``family`` if it is one of :data:`FAMILIES`, else a GenerationError listing them."""
    if family not in FAMILIES:
        raise GenerationError(f"unknown map family {family!r}; families: {', '.join(FAMILIES)}")
    return family


def parse_size(size: str | Sequence[int] | None) -> tuple[int, int] | None:
    """A ``"WxH"`` string or ``(width, height)`` pair as ints; None stays None."""
    if size is None:
        return None
    try:
        if isinstance(size, str):
            w, h = (int(v) for v in size.lower().split("x"))
        else:
            w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise GenerationError(f"size must be WIDTHxHEIGHT in cells (e.g. 20x15), got {size!r}") from None
    return w, h


def check_size(family: str, size: tuple[int, int]) -> tuple[int, int]:
    """``(width, height)`` if the family fits in it, else a GenerationError naming the minimum."""
    w, h = size
    m = MIN_SIDE[check_family(family)]
    if w < m or h < m:
        raise GenerationError(f"a {w}x{h} map is too small for family {family!r}: it needs at least "
                              f"{m}x{m} cells (border included)")
    return w, h


def check_density(density: float | None) -> float | None:
    if density is None:
        return None
    d = float(density)
    if not 0.0 <= d <= 1.0:
        raise GenerationError(f"density must be in [0, 1], got {density!r}")
    return d


def check_training_seeds(low: int, high: int) -> tuple[int, int]:
    """Check that batch seeds ``[low, high)`` may make training data; returns them.

    Raises:
        GenerationError: an empty range, one that overlaps a reserved range (naming it), or one
            outside :data:`TRAINING_SEEDS`.
    """
    low, high = int(low), int(high)
    if high <= low:
        raise GenerationError(f"map seeds {low}:{high} are an empty range; give A:B with A < B "
                              f"(seeds A to B-1)")
    for purpose, (lo, hi) in RESERVED_SEEDS.items():
        if low < hi and lo < high:
            raise GenerationError(
                f"map seeds {low}:{high} overlap {lo}:{hi}, reserved for {purpose}; training data "
                f"takes batch seeds in {TRAINING_SEEDS[0]}:2^32 (docs/procedural.md, Seeds)")
    if not (TRAINING_SEEDS[0] <= low and high <= TRAINING_SEEDS[1]):
        raise GenerationError(f"map seeds {low}:{high} are outside the training range "
                              f"{TRAINING_SEEDS[0]}:2^32 (docs/procedural.md, Seeds)")
    return low, high


def map_rng(seed: int, index: int = 0) -> np.random.Generator:
    """The generator of map ``index`` of the batch with ``seed``: a PCG64 seeded from both alone."""
    if int(seed) < 0 or int(index) < 0:
        raise GenerationError(f"seed and index must be non-negative, got {seed}, {index}")
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(index)])))


# --- families -----------------------------------------------------------------------------
def _walled(h: int, w: int) -> np.ndarray:
    g = np.zeros((h, w), dtype=np.uint8)
    g[[0, -1], :] = 1
    g[:, [0, -1]] = 1
    return g


def _maze(rng: np.random.Generator, h: int, w: int, density: float,
          corridor: int | None = None) -> np.ndarray:
    """A maze of units ``corridor`` cells wide with 1-cell walls, by a randomised depth-first
    search (a perfect maze), then braided: each dead end is opened into a neighbour with
    probability ``1 - density``. Cells left over widen some corridors by one (to at most 3)
    or else thicken the border (:func:`_unit_spans`)."""
    fits = [c for c in (1, 2, 3) if (w - 1) // (c + 1) >= 2 and (h - 1) // (c + 1) >= 2]
    if corridor is None:
        c = int(rng.choice(fits))
    elif corridor in fits:
        c = corridor
    else:
        raise GenerationError(f"corridor width {corridor} does not fit a {w}x{h} maze (fits: {fits})")
    nx, ny = (w - 1) // (c + 1), (h - 1) // (c + 1)
    east = np.zeros((ny, nx), dtype=bool)   # passage from unit (i, j) to (i, j + 1)
    south = np.zeros((ny, nx), dtype=bool)  # passage from unit (i, j) to (i + 1, j)
    seen = np.zeros((ny, nx), dtype=bool)
    start = (int(rng.integers(ny)), int(rng.integers(nx)))
    stack, seen[start] = [start], True
    while stack:
        i, j = stack[-1]
        nbrs = [(i + di, j + dj) for di, dj in ((0, 1), (1, 0), (0, -1), (-1, 0))
                if 0 <= i + di < ny and 0 <= j + dj < nx and not seen[i + di, j + dj]]
        if not nbrs:
            stack.pop()
            continue
        a, b = nbrs[int(rng.integers(len(nbrs)))]
        _open_passage(east, south, (i, j), (a, b))
        seen[a, b] = True
        stack.append((a, b))
    for i, j in rng.permutation([(i, j) for i in range(ny) for j in range(nx)]):
        links = _links(east, south, i, j)
        if len(links) == 1 and rng.random() >= density:
            closed = [n for n in _unit_nbrs(i, j, ny, nx) if n not in links]
            _open_passage(east, south, (i, j), closed[int(rng.integers(len(closed)))])
    g = np.ones((h, w), dtype=np.uint8)
    rows, cols = _unit_spans(rng, h, ny, c), _unit_spans(rng, w, nx, c)
    for i, (r, rh) in enumerate(rows):
        for j, (col, cw) in enumerate(cols):
            g[r:r + rh, col:col + cw] = 0
            if east[i, j]:
                g[r:r + rh, col + cw] = 0
            if south[i, j]:
                g[r + rh, col:col + cw] = 0
    return g


def _unit_spans(rng: np.random.Generator, length: int, n: int, c: int) -> list[tuple[int, int]]:
    """(first cell, width) of ``n`` maze units of width ``c`` along a side of ``length`` cells:
    leftover cells widen random units by one (up to 3 cells), and what is still left over is
    split between the two borders."""
    widths = np.full(n, c)
    spare = length - 1 - n * (c + 1)
    if c < 3:
        grow = rng.permutation(n)[:spare]
        widths[grow] += 1
        spare -= len(grow)
    start = spare // 2 + 1
    spans = []
    for wd in widths:
        spans.append((start, int(wd)))
        start += int(wd) + 1
    return spans


def _unit_nbrs(i: int, j: int, ny: int, nx: int) -> list[tuple[int, int]]:
    return [(i + di, j + dj) for di, dj in ((0, 1), (1, 0), (0, -1), (-1, 0))
            if 0 <= i + di < ny and 0 <= j + dj < nx]


def _links(east: np.ndarray, south: np.ndarray, i: int, j: int) -> list[tuple[int, int]]:
    out = []
    if east[i, j]:
        out.append((i, j + 1))
    if south[i, j]:
        out.append((i + 1, j))
    if j > 0 and east[i, j - 1]:
        out.append((i, j - 1))
    if i > 0 and south[i - 1, j]:
        out.append((i - 1, j))
    return out


def _open_passage(east: np.ndarray, south: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> None:
    (i, j), (k, m) = sorted([tuple(a), tuple(b)])
    if i == k:
        east[i, j] = True
    else:
        south[i, j] = True


def _rooms(rng: np.random.Generator, h: int, w: int, density: float) -> np.ndarray:
    """Recursive division: a region wider than the target room size gets a wall across it with
    one door (1-2 cells), never in line with a door of the walls around it; rooms are at least
    3 cells wide. ``density`` 0 aims at rooms of 12 cells, 1 at rooms of 4."""
    g = _walled(h, w)
    target = 12.0 - 8.0 * density
    regions = [(1, 1, h - 1, w - 1)]  # rows r0..r1-1, columns c0..c1-1 are free
    while regions:
        r0, c0, r1, c1 = regions.pop()
        rh, rw = r1 - r0, c1 - c0
        if max(rh, rw) <= target or max(rh, rw) < 7:
            continue
        across_rows = rh > rw or (rh == rw and rng.random() < 0.5)  # the wall is a row
        lo, hi = (r0, r1) if across_rows else (c0, c1)
        # a wall position must not block a door in the walls that bound the region
        if across_rows:
            ok = [k for k in range(lo + 3, hi - 3) if g[k, c0 - 1] and g[k, c1]]
        else:
            ok = [k for k in range(lo + 3, hi - 3) if g[r0 - 1, k] and g[r1, k]]
        if not ok:
            continue
        k = ok[int(rng.integers(len(ok)))]
        span = (c0, c1) if across_rows else (r0, r1)
        door = int(rng.integers(1, 3))
        d0 = int(rng.integers(span[0], span[1] - door + 1))
        if across_rows:
            g[k, c0:c1] = 1
            g[k, d0:d0 + door] = 0
            regions += [(r0, c0, k, c1), (k + 1, c0, r1, c1)]
        else:
            g[r0:r1, k] = 1
            g[d0:d0 + door, k] = 0
            regions += [(r0, c0, r1, k), (r0, k + 1, r1, c1)]
    return g


def _warehouse(rng: np.random.Generator, h: int, w: int, density: float) -> np.ndarray:
    """A block of parallel shelf rows (1-2 cells thick, 2-3 cell aisles, cross aisles every 4-8
    cells) over part of the floor, then boxes of 1-2 x 1-2 cells at random until obstacles cover
    ``density`` of the interior."""
    g = _walled(h, w)
    if min(h, w) >= 10:
        bh, bw = int(rng.integers((h - 2) // 3, (h - 2) * 2 // 3 + 1)), \
            int(rng.integers((w - 2) // 3, (w - 2) * 2 // 3 + 1))
        r0, c0 = int(rng.integers(2, h - 1 - bh)), int(rng.integers(2, w - 1 - bw))
        block = np.zeros((bh, bw), dtype=np.uint8)
        rows_across = rng.random() < 0.5
        length = bw if rows_across else bh
        thick, aisle = int(rng.integers(1, 3)), int(rng.integers(2, 4))
        seg = int(rng.integers(4, 9))
        along = np.ones(length, dtype=np.uint8)
        for s in range(seg, length, seg + 2):
            along[s:s + 2] = 0
        for k in range(0, (bh if rows_across else bw) - thick + 1, thick + aisle):
            if rows_across:
                block[k:k + thick, :] = along
            else:
                block[:, k:k + thick] = along[:, None]
        g[r0:r0 + bh, c0:c0 + bw] |= block
    interior = (h - 2) * (w - 2)
    for _ in range(4 * interior):
        if g[1:-1, 1:-1].sum() >= density * interior:
            break
        bh, bw = int(rng.integers(1, 3)), int(rng.integers(1, 3))
        r, c = int(rng.integers(1, h - bh)), int(rng.integers(1, w - bw))
        g[r:r + bh, c:c + bw] = 1
    return g


def _forest(rng: np.random.Generator, h: int, w: int, density: float) -> np.ndarray:
    """Single-cell pillars, each interior cell one with probability ``density``."""
    g = _walled(h, w)
    g[1:-1, 1:-1] = rng.random((h - 2, w - 2)) < density
    return g


def _mixed(rng: np.random.Generator, h: int, w: int, density: float | None) -> np.ndarray:
    """Two to four regions side by side (bands along the longer side, or 2 x 2 quarters when both
    sides are long enough), each drawn by a different base family; neighbouring regions share a
    wall, which :func:`repair` opens."""
    quarters = min(h, w) >= 2 * MIN_SIDE["mixed"] - 1 and rng.random() < 0.5
    n_rows, n_cols = (2, 2) if quarters else ((1, 2) if w >= h else (2, 1))
    if not quarters and rng.random() < 0.5 and max(h, w) >= 3 * 8:
        n_rows, n_cols = (1, 3) if w >= h else (3, 1)
    cuts_r = np.linspace(0, h - 1, n_rows + 1).round().astype(int)
    cuts_c = np.linspace(0, w - 1, n_cols + 1).round().astype(int)
    families = rng.permutation(len(BASE_FAMILIES))
    g = np.ones((h, w), dtype=np.uint8)
    k = 0
    for a in range(n_rows):
        for b in range(n_cols):
            fam = BASE_FAMILIES[families[k % len(families)]]
            k += 1
            (r0, r1), (c0, c1) = cuts_r[a:a + 2], cuts_c[b:b + 2]
            sub = _draw(fam, rng, r1 - r0 + 1, c1 - c0 + 1, density)
            g[r0:r1 + 1, c0:c1 + 1] = sub
    return g


def _draw(family: str, rng: np.random.Generator, h: int, w: int, density: float | None) -> np.ndarray:
    """The raw grid of one family before :func:`repair`."""
    if family == "mixed":
        return _mixed(rng, h, w, density)
    if density is None:
        density = float(rng.uniform(*DEFAULT_DENSITY[family]))
    if min(h, w) < MIN_SIDE[family]:  # a region of a mixed map too small for this family
        return _forest(rng, h, w, 0.0)
    return {"maze": _maze, "rooms": _rooms, "warehouse": _warehouse, "forest": _forest}[family](
        rng, h, w, density)


# --- connectivity -------------------------------------------------------------------------
def free_regions(grid: np.ndarray) -> tuple[np.ndarray, int]:
    """4-connected labels of the free cells (0 = wall) and how many regions there are."""
    return ndimage.label(np.asarray(grid) == 0)


def repair(grid: np.ndarray, rng: np.random.Generator, min_pocket: int = MIN_POCKET,
           max_tunnel: int = MAX_TUNNEL) -> np.ndarray:
    """Close the border and leave exactly one 4-connected free region.

    Repeatedly: pockets smaller than ``min_pocket`` cells are filled; every other pocket that a
    straight run of at most ``max_tunnel`` wall cells separates from the largest region gets the
    shortest such run opened (one per pocket, chosen with ``rng``); when no pocket can be joined,
    the rest are filled.
    """
    g = np.asarray(grid, dtype=np.uint8).copy()
    g[[0, -1], :] = 1
    g[:, [0, -1]] = 1
    h, w = g.shape
    while True:
        lab, n = free_regions(g)
        if n <= 1:
            return g
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        main = int(np.argmax(sizes))
        small = sizes < min_pocket
        small[main] = False
        g[small[lab] & (lab > 0)] = 1
        lab[small[lab]] = 0
        joins: dict[int, list[list[tuple[int, int]]]] = {}
        for length in range(1, max_tunnel + 1):
            for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0)):
                for r, c in np.argwhere(lab == main):
                    end = (r + (length + 1) * dr, c + (length + 1) * dc)
                    if not (0 <= end[0] < h and 0 <= end[1] < w):
                        continue
                    pocket = int(lab[end])
                    if pocket in (0, main):
                        continue
                    run = [(int(r + k * dr), int(c + k * dc)) for k in range(1, length + 1)]
                    if all(0 < a < h - 1 and 0 < b < w - 1 and g[a, b] for a, b in run):
                        joins.setdefault(pocket, []).append(run)
            if joins:
                break
        if not joins:
            g[(lab > 0) & (lab != main)] = 1
            return g
        for pocket in sorted(joins):
            runs = joins[pocket]
            for cell in runs[int(rng.integers(len(runs)))]:
                g[cell] = 0


def check_connected(grid: np.ndarray, name: str = "<map>") -> None:
    """Raise GenerationError unless the border is closed and the free cells form one region."""
    g = np.asarray(grid)
    if g[[0, -1], :].min() == 0 or g[:, [0, -1]].min() == 0:
        raise GenerationError(f"{name}: the border is not closed")
    _, n = free_regions(g)
    if n != 1:
        raise GenerationError(f"{name}: {n} free regions, expected exactly one")


# --- maps ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class MapSpec:
    """What one generated map was drawn from (kept for tables and reproducibility)."""

    name: str
    family: str
    seed: int
    index: int
    width: int
    height: int
    density: float | None


def generate_grid(family: str, rng: np.random.Generator, size: tuple[int, int],
                  density: float | None = None, name: str = "<map>") -> np.ndarray:
    """One repaired 0/1 grid of ``family`` at ``size = (width, height)``.

    Raises:
        GenerationError: an unknown family, a size below the family's minimum, a density outside
            [0, 1], or a density that leaves no free region covering at least
            :data:`MIN_REGION_SHARE` of the interior.
    """
    w, h = check_size(family, size)
    density = check_density(density)
    g = repair(_draw(family, rng, h, w, density), rng)
    interior = (h - 2) * (w - 2)
    share = (g[1:-1, 1:-1] == 0).sum() / interior
    if share < MIN_REGION_SHARE:
        shown = "its default density" if density is None else f"density {density:g}"
        raise GenerationError(
            f"{name}: {family} at {shown} leaves no connected free region: the largest covers "
            f"{share:.0%} of the {w}x{h} map (needs {MIN_REGION_SHARE:.0%}); lower the density")
    check_connected(g, name)
    return g


def generate_map(family: str, seed: int, index: int = 0, size: tuple[int, int] | str | None = None,
                 density: float | None = None, cell_size: float = 1.0) -> tuple[Maze, MapSpec]:
    """Map ``index`` of the batch ``seed``: a :class:`Maze` and the spec it was drawn from.

    Without ``size`` each side is drawn from :data:`DEFAULT_SIDES` (at least the family's minimum).
    """
    check_family(family)
    rng = map_rng(seed, index)
    size = parse_size(size)
    if size is None:
        lo = max(DEFAULT_SIDES[0], MIN_SIDE[family])
        size = (int(rng.integers(lo, DEFAULT_SIDES[1] + 1)), int(rng.integers(lo, DEFAULT_SIDES[1] + 1)))
    name = f"{family}-s{seed}-{index:04d}"
    grid = generate_grid(family, rng, size, density, name)
    return Maze(grid, float(cell_size), name), MapSpec(name, family, int(seed), int(index), *size, density)


# --- scenarios ----------------------------------------------------------------------------
def get_robot(robot: str):
    """The robot model of a registered robot (:mod:`ditree_envs.robots`), imported on first use
    (the ant loads MuJoCo)."""
    from .robots import UnknownRobotError
    from .robots import get_robot as registered

    try:
        return registered(robot).make_robot()
    except UnknownRobotError as exc:
        raise GenerationError(str(exc)) from None


def fitting_cells(maze: Maze, robot) -> np.ndarray:
    """``bool[H, W]``: free cells where the robot at rest at the cell's centre is collision-free
    at every heading in steps of 45 deg, by the robot's own ``in_collision`` (the envs' check)."""
    free = maze.free_cells()
    ok = np.zeros(maze.shape, dtype=bool)
    if len(free) == 0:
        return ok
    xy = maze.cell_to_world(free)
    states = np.stack([[robot.start_state(p, d) for d in _FIT_HEADINGS] for p in xy])
    fits = ~robot.in_collision(maze, states).any(axis=1)
    ok[free[fits, 0], free[fits, 1]] = True
    return ok


@dataclass(frozen=True)
class ScenarioRow:
    """One row of a scenario table in the paper's columns."""

    scenario_name: str
    maze_name: str
    start_cell: tuple[int, int]
    start_deg: int
    goal_cell: tuple[int, int]

    def as_csv(self) -> list:
        return [self.scenario_name, self.maze_name, *self.start_cell, self.start_deg, *self.goal_cell]


def default_min_distance(maze: Maze) -> int:
    """A quarter of the map's perimeter in cells: far enough to cross a good part of the map."""
    h, w = maze.shape
    return max(2, (h + w) // 4)


def draw_scenario(maze: Maze, robot, rng: np.random.Generator, min_distance: int | None = None,
                  name: str | None = None, tries: int = 30) -> ScenarioRow:
    """A start (with a uniform heading in whole degrees) and a goal, both in cells the robot fits
    (:func:`fitting_cells`), at least ``min_distance`` cells apart along 4-connected free cells.

    Raises:
        GenerationError: the map is too small for the robot: fewer than two cells fit it, or no
            pair that fits is ``min_distance`` cells apart.
    """
    dmin = default_min_distance(maze) if min_distance is None else int(min_distance)
    if dmin < 1:
        raise GenerationError(f"min_distance must be at least 1 cell, got {min_distance!r}")
    ok = fitting_cells(maze, robot)
    cells = np.argwhere(ok)
    label = f"map {maze.name!r} ({maze.shape[1]}x{maze.shape[0]})"
    if len(cells) < 2:
        raise GenerationError(f"{label} is too small for the {robot.name}: {len(cells)} cell(s) fit it")
    farthest = 0
    for _ in range(tries):
        start = tuple(int(v) for v in cells[rng.integers(len(cells))])
        dist = maze.cell_distances(start)
        far = ok & (dist >= dmin) & np.isfinite(dist)
        farthest = max(farthest, int(np.where(ok & np.isfinite(dist), dist, 0).max()))
        goals = np.argwhere(far)
        if len(goals) == 0:
            continue
        goal = tuple(int(v) for v in goals[rng.integers(len(goals))])
        for _ in range(100):
            deg = int(rng.integers(360))
            if not robot.in_collision(maze, robot.start_state(maze.cell_to_world(start), deg)[None])[0]:
                return ScenarioRow(name or maze.name, maze.name, start, deg, goal)
    raise GenerationError(f"{label} is too small for the {robot.name} with min_distance {dmin}: no two "
                          f"cells it fits are {dmin} cells apart (farthest pair found: {farthest}); "
                          f"use a larger size or a smaller min_distance")


# --- batches and files --------------------------------------------------------------------
def generate_batch(families: Sequence[str], count: int, seed: int, size=None, density: float | None = None,
                   robot: str = "car", min_distance: int | None = None
                   ) -> tuple[list[tuple[Maze, MapSpec]], list[ScenarioRow]]:
    """``count`` maps spread round-robin over ``families`` (map ``i`` is of ``families[i % k]``),
    one scenario each; the scenario of map ``i`` is drawn from the map's own generator."""
    if int(count) < 1:
        raise GenerationError(f"count must be at least 1, got {count}")
    if not 0 <= int(seed) < ENV_SEEDS[0]:
        raise GenerationError(f"a batch seed must be in [0, 2^32) (the procedural envs draw above), "
                              f"got {seed}")
    if not families:
        raise GenerationError(f"give at least one family; families: {', '.join(FAMILIES)}")
    for f in families:
        check_family(f)
    size = parse_size(size)
    density = check_density(density)
    bot = get_robot(robot)
    maps, rows = [], []
    for i in range(int(count)):
        family = families[i % len(families)]
        if size is not None:
            check_size(family, size)
        maze, spec = generate_map(family, seed, i, size, density)
        scenario_rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), i, 1])))
        rows.append(draw_scenario(maze.scaled(bot.cell_size), bot, scenario_rng, min_distance))
        maps.append((maze, spec))
    return maps, rows


def grid_csv(grid: np.ndarray) -> str:
    """A grid in the paper's map format: one line per row, cells ``0``/``1`` separated by commas."""
    return "".join(",".join(str(int(v)) for v in row) + "\n" for row in np.asarray(grid))


def write_batch(out: str | os.PathLike, maps: Sequence[tuple[Maze, MapSpec]],
                rows: Sequence[ScenarioRow]) -> Path:
    """Write ``out/maps/<name>.csv`` and ``out/scenarios.csv`` atomically: everything goes into a
    hidden folder beside ``out`` that is renamed to ``out`` at the end, so a killed run leaves
    no ``out`` at all. ``out`` must not exist yet (or be an empty folder)."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise GenerationError(f"{out} already exists and is not an empty folder; choose another or remove it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; the result is an ordinary folder
        (tmp / "maps").mkdir()
        for maze, _ in maps:
            (tmp / "maps" / f"{maze.name}.csv").write_text(grid_csv(maze.grid))
        with open(tmp / "scenarios.csv", "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(SCENARIO_COLUMNS)
            w.writerows(r.as_csv() for r in rows)
        with open(tmp / "maps.csv", "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(["maze_name", "family", "seed", "index", "width", "height", "density"])
            w.writerows([s.name, s.family, s.seed, s.index, s.width, s.height,
                         "" if s.density is None else s.density] for _, s in maps)
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


# --- per-reset problems for the procedural envs -------------------------------------------
#: The map seeds the procedural envs draw from, [low, high): above every seed range that
#: docs/procedural.md gives to batches, so an env never redraws a suite's or a split's map.
ENV_SEEDS = (2**32, 2**33)
#: The keys ``reset(options=...)`` of a procedural env takes.
ENV_OPTION_KEYS = frozenset({"family", "size", "density", "min_distance"})


class ProceduralProblems:
    """Draws a new map and a scenario on it from an env's ``np_random`` at each reset.

    Args:
        robot: a registered robot (``"car"``, ``"ant"``, ...): whose footprint the start and goal must fit.
        families: the families a reset draws from, uniformly, when ``options`` names none.
        sides: (smallest, largest) side in cells drawn when ``options`` gives no size; the
            largest also bounds any size an option asks for (the observation space covers it).
        density, min_distance: defaults for the options of the same names (None: drawn per map,
            and a quarter of the map's perimeter).
    """

    def __init__(self, robot: str, families: Sequence[str] | None = None,
                 sides: tuple[int, int] = DEFAULT_SIDES, density: float | None = None,
                 min_distance: int | None = None):
        self.robot = get_robot(robot)
        self.families = tuple(check_family(f) for f in (FAMILIES if families is None else families))
        if not self.families:
            raise GenerationError(f"give at least one family; families: {', '.join(FAMILIES)}")
        lo, hi = (int(v) for v in sides)
        for f in self.families:
            check_size(f, (hi, hi))
        if lo > hi:
            raise GenerationError(f"sides must be (smallest, largest), got {sides!r}")
        self.sides = (lo, hi)
        self.density = check_density(density)
        self.min_distance = min_distance

    def bounding_maze(self) -> Maze:
        """A walled map of the largest size: the extent an env's observation space must cover."""
        hi = self.sides[1]
        return Maze(_walled(hi, hi), self.robot.cell_size, "procedural")

    def draw(self, rng: np.random.Generator, options: dict | None = None) -> tuple[Maze, ScenarioRow]:
        """A map (at the robot's cell size) and one scenario on it, from ``rng`` and ``options``
        (``family``, ``size`` as ``(width, height)`` or ``"WxH"``, ``density``, ``min_distance``)."""
        options = dict(options or {})
        unknown = set(options) - ENV_OPTION_KEYS
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: {sorted(ENV_OPTION_KEYS)}")
        family = options.get("family")
        if family is None:
            family = self.families[int(rng.integers(len(self.families)))]
        check_family(family)
        size = parse_size(options.get("size"))
        hi = self.sides[1]
        if size is None:
            lo = min(max(self.sides[0], MIN_SIDE[family]), hi)
            size = (int(rng.integers(lo, hi + 1)), int(rng.integers(lo, hi + 1)))
        elif max(size) > hi:
            raise GenerationError(f"size {size[0]}x{size[1]} is larger than this env's largest side {hi} "
                                  f"(make it with sides=(..., {max(size)}))")
        density = options.get("density", self.density)
        min_distance = options.get("min_distance", self.min_distance)
        seed = int(rng.integers(ENV_SEEDS[0], ENV_SEEDS[1]))
        maze, _ = generate_map(family, seed, 0, size, density, self.robot.cell_size)
        return maze, draw_scenario(maze, self.robot, rng, min_distance)
