"""A map heuristic for the tree: shortest-path distance to the goal around the walls, and subgoals.

:class:`GeodesicGuide` lays a grid of points over the maze (``points_per_cell`` per cell side),
keeps the points where the robot's smallest footprint disc fits (an optimistic free space: a
passage the grid calls open may still be too narrow for the whole footprint, never the other way
round), and runs Dijkstra from the goal over the 8-connected points. That gives

* :meth:`cost_to_go`: the length of the shortest grid path from a position to the goal, walls
  in the way counted (``inf`` where no free point is near or none reaches the goal);
* :meth:`subgoal`: the point that path reaches ``lookahead_m`` metres on (the goal itself when it
  is closer).

The tree uses the first to pick which nodes its goal-biased expansions grow from
(``guide_pool``), and the policy aims at the second instead of at a goal behind a wall
(``guide_lookahead_m``): :class:`~planners.tree.RRTBackbone` builds the guide when a search starts
(its cost is in the planning time) and hands it to the sampler in the
:class:`~planners.tree.SampleContext`. Neither changes what a path may be: every edge is still
simulated and checked, so a bad subgoal costs time, not validity.
"""

from __future__ import annotations

import math

import numpy as np

from ditree_envs.collision import DiscChecker
from ditree_envs.maze import Maze

# the 8 neighbours of a grid point (row, col offsets)
_STEPS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def footprint_radius(robot) -> float:
    """The smallest collision disc of ``robot`` (its registry footprint), else 0."""
    from ditree_envs.robots import find_robot

    spec = find_robot(getattr(robot, "name", ""))
    radii = [r for _, r in spec.footprint] if spec is not None and spec.footprint else []
    return float(min(radii)) if radii else 0.0


def grid_shortest_paths(free: np.ndarray, res: float, source: int) -> tuple[np.ndarray, np.ndarray]:
    """Dijkstra from grid point ``source`` (a flat index) over the 8-connected points of the
    ``free[H, W]`` mask, a step of ``(dr, dc)`` costing ``hypot(dr, dc) * res`` and a diagonal
    step needing both points beside it free: per point, the distance (``inf`` where unreached)
    and the predecessor on a shortest path (negative at the source and where unreached).

    The compiled kernel runs where it is built (about a millisecond on the ant's largest maps);
    scipy's csgraph otherwise, imported here and not with the module, because its import
    (0.1-0.3 s) would land in the planning time of every guided search in a fresh process."""
    from ditree_envs import kernels

    H, W = free.shape
    if kernels.grid_dijkstra is not None:
        dist = np.empty(H * W)
        pred = np.empty(H * W, dtype=np.intp)
        kernels.grid_dijkstra(np.ascontiguousarray(free, dtype=np.uint8).ravel(), H, W, float(res),
                              int(source), dist, pred)
        return dist, pred
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    flat = free.ravel()
    idx = np.arange(H * W).reshape(H, W)
    src, dst, w = [], [], []
    for dr, dc in _STEPS:
        a = idx[max(0, -dr):H - max(0, dr), max(0, -dc):W - max(0, dc)].ravel()
        b = a + dr * W + dc
        ok = flat[a] & flat[b]
        if dr and dc:
            ok &= flat[a + dr * W] & flat[a + dc]
        src.append(a[ok])
        dst.append(b[ok])
        w.append(np.full(int(ok.sum()), np.hypot(dr, dc) * res))
    n = H * W
    graph = csr_matrix((np.concatenate(w), (np.concatenate(src), np.concatenate(dst))), shape=(n, n))
    return dijkstra(graph, directed=False, indices=int(source), return_predecessors=True)


class GeodesicGuide:
    """Shortest-path distances to ``goal`` on a grid over ``maze`` (see the module docstring).

    Args:
        maze: the map.
        goal: the goal position ``(x, y)``.
        radius: the disc that must fit at a grid point for it to be free [m].
        points_per_cell: grid points per cell side (the ant's 4 m cells: 1 m apart).
        lookahead_m: how far along the path :meth:`subgoal` looks.
    """

    def __init__(self, maze: Maze, goal, radius: float = 0.0, points_per_cell: int = 4,
                 lookahead_m: float = 0.0):
        if points_per_cell < 1:
            raise ValueError(f"points_per_cell must be >= 1, got {points_per_cell}")
        if not (np.isfinite(lookahead_m) and lookahead_m >= 0):
            raise ValueError(f"lookahead_m must be a finite number >= 0, got {lookahead_m}")
        goal = np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
        if not np.isfinite(goal).all():
            raise ValueError(f"the goal must be finite, got {goal}")
        self.maze = maze
        self.goal = goal
        self.res = maze.cell_size / points_per_cell
        H, W = maze.shape[0] * points_per_cell, maze.shape[1] * points_per_cell
        self.shape = (H, W)
        xmin, _, _, ymax = maze.bounds
        self._x0, self._y0 = xmin + 0.5 * self.res, ymax - 0.5 * self.res  # point (0, 0)
        rows, cols = np.mgrid[0:H, 0:W]
        self.xy = np.stack([self._x0 + cols * self.res, self._y0 - rows * self.res], axis=-1).reshape(-1, 2)
        r = min(float(radius), 0.999 * maze.cell_size / 2)
        free = ~DiscChecker(maze, max(r, 0.0)).collides(self.xy[:, 0], self.xy[:, 1])
        self.free = free
        candidates = np.flatnonzero(free)
        if len(candidates) == 0:
            raise ValueError(f"no grid point of map {maze.name!r} has room for a {r:.3g} m disc")
        self.goal_point = int(candidates[np.argmin(((self.xy[candidates] - goal) ** 2).sum(axis=1))])
        dist, pred = grid_shortest_paths(free.reshape(H, W), self.res, self.goal_point)
        self.dist = dist + float(np.hypot(*(self.xy[self.goal_point] - goal)))
        self.dist[~free] = np.inf
        self.pred = np.where(pred < 0, np.arange(H * W), pred)  # the goal point (and the unreached) stay
        self.lookahead_m = float(lookahead_m)
        self.ahead = self._ahead(self.lookahead_m)
        self._aheads = {self.lookahead_m: self.ahead}   # per lookahead, built on first use

    def _ahead(self, lookahead_m: float) -> np.ndarray:
        """Per grid point, the first point on its path at least ``lookahead_m`` nearer the goal."""
        ahead = np.arange(len(self.dist))
        target = self.dist - lookahead_m
        for _ in range(int(np.ceil(lookahead_m / self.res)) + 1):
            move = self.dist[ahead] > target
            if not move.any():
                break
            ahead = np.where(move, self.pred[ahead], ahead)
        return ahead

    def _grid_cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (row, column) of the grid point nearest each position ``xy[K, 2]`` (may lie
        outside the grid)."""
        c = np.rint((xy[:, 0] - self._x0) / self.res).astype(np.intp)
        r = np.rint((self._y0 - xy[:, 1]) / self.res).astype(np.intp)
        return r, c

    def _grid_points(self, r: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Whether each (row, column) lies on the grid, and its flat point index (0 where not)."""
        H, W = self.shape
        inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
        return inside, np.where(inside, np.clip(r, 0, H - 1) * W + np.clip(c, 0, W - 1), 0)

    def _nearest_points(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per position, the grid point of the 3 x 3 points around it with the least
        ``dist + |xy - point|``, and that value (``inf`` where none is free and reached)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        r0, c0 = self._grid_cells(xy)
        best = np.full(len(xy), np.inf)
        point = np.full(len(xy), self.goal_point, dtype=np.intp)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                inside, p = self._grid_points(r0 + dr, c0 + dc)
                v = np.where(inside, self.dist[p] + np.hypot(*(xy - self.xy[p]).T), np.inf)
                better = v < best
                best = np.where(better, v, best)
                point = np.where(better, p, point)
        return point, best

    #: The most an 8-connected grid path is longer than the straight segment it stands for.
    OCTILE = 1.0 / np.cos(np.pi / 8)   # 1.0824

    def lower_bound(self, xy) -> np.ndarray:
        """A lower bound of the shortest route from each position ``xy[..., 2]`` to the goal [m],
        walls in the way counted: the nearest grid point's :meth:`cost_to_go` shrunk by the grid
        path's largest excess over a straight one (:attr:`OCTILE`) and two grid steps (a grid path
        bends at grid points, a robot between them), less the way to that point; 0 where the
        nearest point is not free or has no route (the heuristic knows nothing there).

        Built on the optimistic free space (a passage the grid calls open may be too narrow, never
        the other way round), so it is below the true route except where a passage narrower than
        the grid's step is missed: for pruning, which may cost optimality, never validity."""
        xy = np.asarray(xy, dtype=np.float64)
        flat = xy.reshape(-1, 2)
        self._lower_bound_table()
        inside, p = self._grid_points(*self._grid_cells(flat))
        out = np.where(inside, self._lb[p] - np.hypot(*(flat - self.xy[p]).T), 0.0)
        return np.maximum(out, 0.0).reshape(xy.shape[:-1])

    def lower_bound_at(self, x: float, y: float) -> float:
        """:meth:`lower_bound` of one position, without numpy's per-call overhead (a tree's
        insert asks for one node at a time)."""
        self._lower_bound_table()
        c = round((x - self._x0) / self.res)
        r = round((self._y0 - y) / self.res)
        H, W = self.shape
        if not (0 <= r < H and 0 <= c < W):
            return 0.0
        p = r * W + c
        px, py = self._x0 + c * self.res, self._y0 - r * self.res
        return max(self._lb_list[p] - math.hypot(x - px, y - py), 0.0)

    def _lower_bound_table(self) -> None:
        """Per grid point, its route length shrunk as :meth:`lower_bound` says (built once)."""
        if not hasattr(self, "_lb"):
            lb = self.dist / self.OCTILE - 2.0 * self.res
            self._lb = np.where(np.isfinite(lb), np.maximum(lb, 0.0), 0.0)
            self._lb_list = self._lb.tolist()

    def cost_to_go(self, xy) -> np.ndarray:
        """Shortest grid-path length from each position ``xy[..., 2]`` to the goal [m]."""
        xy = np.asarray(xy, dtype=np.float64)
        return self._nearest_points(xy)[1].reshape(xy.shape[:-1])

    def subgoal(self, xy, lookahead_m: float | None = None) -> np.ndarray:
        """Per position ``xy[K, 2]``, the point ``lookahead_m`` (None: the guide's own) along its
        shortest path (the goal where the goal is closer than that, or where no path is known;
        always the goal when the lookahead is 0)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        L = self.lookahead_m if lookahead_m is None else float(lookahead_m)
        if not (np.isfinite(L) and L >= 0):
            raise ValueError(f"lookahead_m must be a finite number >= 0, got {lookahead_m}")
        if L <= 0:
            return np.tile(self.goal, (len(xy), 1))
        if L not in self._aheads:
            self._aheads[L] = self._ahead(L)
        ahead = self._aheads[L]
        point, h = self._nearest_points(xy)
        out = self.xy[ahead[point]].copy()
        at_goal = ~np.isfinite(h) | (h <= L) | (ahead[point] == self.goal_point)
        out[at_goal] = self.goal
        return out
