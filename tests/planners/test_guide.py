"""The map heuristic (planners/guide.py): grid distances around walls, subgoals along them, and
the tree's guided selection and the policy's guided targets."""

from __future__ import annotations

import numpy as np
import pytest

from ditree_envs.car.robot import CAR
from ditree_envs.collision import DiscChecker
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem
from planners import make_planner
from planners.base import Deadline
from planners.guide import GeodesicGuide, footprint_radius
from planners.tree import SampleContext, Tree

# a U: from the top-left cell the goal (bottom-left) is 2 cells away as the crow flies, 10 around
U = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1],
]
CLOSED = [[1, 1, 1, 1, 1], [1, 0, 1, 0, 1], [1, 1, 1, 1, 1]]  # two cells, no way between


def _guide(grid, goal_cell, cell=1.0, radius=0.1, lookahead=0.0):
    maze = Maze.load(grid, cell_size=cell, name="u")
    return maze, GeodesicGuide(maze, maze.cell_to_world(goal_cell), radius, lookahead_m=lookahead)


def test_the_distance_goes_around_the_wall_and_is_infinite_where_no_way_leads():
    maze, g = _guide(U, (3, 1))
    start = maze.cell_to_world((1, 1))
    h = float(g.cost_to_go(start))
    assert np.linalg.norm(start - g.goal) == pytest.approx(2.0)
    assert 8.0 <= h <= 10.0, h  # at least round the wall's end; at most the centre line (10 cells)
    assert g.cost_to_go(g.goal) == pytest.approx(0.0, abs=0.4)  # within a grid step (0.35 m)
    # the cost shrinks along the corridor, cell by cell
    path = [(1, 1), (1, 3), (1, 5), (3, 5), (3, 3), (3, 1)]
    hs = g.cost_to_go(maze.cell_to_world(path))
    assert (np.diff(hs) < 0).all(), hs
    m, closed = _guide(CLOSED, (1, 1))
    assert np.isfinite(closed.cost_to_go(m.cell_to_world((1, 1))))
    assert np.isinf(closed.cost_to_go(m.cell_to_world((1, 3))))
    np.testing.assert_array_equal(closed.subgoal(m.cell_to_world([(1, 3)])), closed.goal[None])


def test_the_lower_bound_is_below_the_route_round_the_walls_and_above_the_straight_line():
    """``lower_bound``: below the grid distance everywhere, and below the true route from the
    U's top corridor to the goal in the bottom one (which passes outside both corners of the
    wall's end), yet far above the 2 m straight line; 0 outside the map; ``lower_bound_at``
    gives the same values one position at a time."""
    maze, g = _guide(U, (3, 1))
    rng = np.random.default_rng(0)
    xy = g.xy[g.free] + rng.uniform(-0.12, 0.12, (int(g.free.sum()), 2))
    lb = g.lower_bound(xy)
    assert (lb >= 0).all() and (lb <= g.cost_to_go(xy) + 1e-9).all()
    np.testing.assert_array_equal(lb, [g.lower_bound_at(x, y) for x, y in xy])
    end = maze.cell_to_world((2, 4))
    top, bottom = end + [0.5, 0.5], end + [0.5, -0.5]   # the wall end's corners
    top_row = np.array([maze.cell_to_world((1, c)) for c in range(1, 5)])
    top_row = top_row + rng.uniform(-0.35, 0.35, top_row.shape)
    route = (np.linalg.norm(top_row - top, axis=1) + 1.0 + np.linalg.norm(bottom - g.goal))
    lb_top = g.lower_bound(top_row)
    assert (lb_top <= route).all(), (lb_top, route)
    start = maze.cell_to_world((1, 1))
    assert g.lower_bound(start) > 3 * np.linalg.norm(start - g.goal)   # 2 m as the crow flies
    assert g.lower_bound(np.array([[-50.0, 0.0]]))[0] == 0.0 and g.lower_bound_at(-50.0, 0.0) == 0.0


def test_subgoals_lie_the_lookahead_along_the_path_in_free_space():
    maze, g = _guide(U, (3, 1), lookahead=3.0)
    starts = maze.cell_to_world([(1, 1), (1, 2), (1, 5), (3, 4)])
    sub = g.subgoal(starts)
    h, hs = g.cost_to_go(starts), g.cost_to_go(sub)
    far = h > 3.0 + 0.5
    assert far[:3].all()
    # 3 m nearer the goal, give or take a grid step (0.35 m) and the start's offset from the grid
    assert ((h[far] - hs[far] > 2.8) & (h[far] - hs[far] < 3.8)).all(), h - hs
    assert not DiscChecker(maze, 0.1).collides(sub[:, 0], sub[:, 1]).any()
    # from the top-left the subgoal lies along the top corridor (the way round), not south
    assert sub[0, 1] == pytest.approx(starts[0, 1], abs=0.4) and sub[0, 0] > starts[0, 0] + 2.0
    np.testing.assert_array_equal(sub[~far], np.broadcast_to(g.goal, sub[~far].shape))  # near: the goal
    _, none = _guide(U, (3, 1), lookahead=0.0)
    np.testing.assert_array_equal(none.subgoal(starts), np.broadcast_to(none.goal, starts.shape))


def test_a_subgoal_can_look_further_than_the_guides_own_lookahead():
    maze, g = _guide(U, (3, 1), lookahead=2.0)
    _, g5 = _guide(U, (3, 1), lookahead=5.0)
    starts = maze.cell_to_world([(1, 1), (1, 3), (3, 5)])
    np.testing.assert_array_equal(g.subgoal(starts, 5.0), g5.subgoal(starts))
    np.testing.assert_array_equal(g.subgoal(starts), g.subgoal(starts, 2.0))  # its own is unchanged
    far = starts[:2]   # more than 5 m from the goal: the further subgoal is about 3 m nearer it
    assert (g.cost_to_go(g.subgoal(far, 5.0)) < g.cost_to_go(g.subgoal(far)) - 2.0).all()
    np.testing.assert_array_equal(g.subgoal(starts, 0.0), np.broadcast_to(g.goal, starts.shape))
    with pytest.raises(ValueError, match="lookahead_m"):
        g.subgoal(starts, float("nan"))


def test_the_footprint_closes_passages_it_does_not_fit():
    maze = Maze.load(U, cell_size=1.0, name="u")
    wide = GeodesicGuide(maze, maze.cell_to_world((3, 1)), 0.1)
    assert footprint_radius(CAR) == pytest.approx(0.10)
    assert wide.free.mean() > GeodesicGuide(maze, maze.cell_to_world((3, 1)), 0.45).free.mean()
    with pytest.raises(ValueError, match="lookahead_m"):
        GeodesicGuide(maze, maze.cell_to_world((3, 1)), lookahead_m=-1.0)
    with pytest.raises(ValueError, match="goal must be finite"):
        GeodesicGuide(maze, [np.nan, 0.0])


def test_the_compiled_dijkstra_gives_scipys_distances(monkeypatch):
    """The C kernel's grid Dijkstra and scipy's csgraph (the fallback where the kernels are not
    built) give the same distances, the same reached points, and predecessors that lie on a
    shortest path, on random grids with walls; the guide is the same either way."""
    from ditree_envs import kernels
    from planners.guide import grid_shortest_paths

    if kernels.grid_dijkstra is None:
        pytest.skip("the C kernels are not built")
    rng = np.random.default_rng(3)
    for H, W in [(1, 1), (1, 7), (9, 5), (30, 41)]:
        free = rng.random((H, W)) > 0.3
        src = int(rng.choice(np.flatnonzero(free.ravel()))) if free.any() else 0
        free.ravel()[src] = True
        dist, pred = grid_shortest_paths(free, 0.25, src)
        with monkeypatch.context() as m:
            m.setattr(kernels, "grid_dijkstra", None)
            ref, _ = grid_shortest_paths(free, 0.25, src)
        reached = np.isfinite(ref)
        assert (np.isfinite(dist) == reached).all() and dist[src] == 0.0 and pred[src] < 0
        np.testing.assert_allclose(dist[reached], ref[reached], rtol=1e-12, atol=0)
        for v in np.flatnonzero(reached & (np.arange(H * W) != src)):
            (r, c), (pr, pc) = divmod(int(v), W), divmod(int(pred[v]), W)
            assert max(abs(r - pr), abs(c - pc)) == 1
            assert dist[v] == pytest.approx(dist[pred[v]] + 0.25 * np.hypot(r - pr, c - pc), rel=1e-12)
        assert (pred[~reached] < 0).all()
    maze, g = _guide(U, (3, 1))
    with monkeypatch.context() as m:
        m.setattr(kernels, "grid_dijkstra", None)
        h = GeodesicGuide(maze, maze.cell_to_world((3, 1)), 0.1)
    np.testing.assert_array_equal(g.dist, h.dist)


def _u_problem() -> PlanningProblem:
    maze = Maze.load(U, name="u")
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world((1, 1)), 0.0),
                           maze.cell_to_world((3, 1)), CAR.goal_tolerance, name="u")


def test_guided_selection_draws_from_the_nodes_nearest_the_goal_around_the_walls():
    problem = _u_problem()
    planner = make_planner("rrt-uniform", guide_pool=2)
    backbone = planner.backbone
    tree = Tree(problem.start, problem.action_dim)
    backbone.reset(problem, tree)
    cells = [(1, 2), (1, 5), (3, 5), (3, 3), (1, 3)]  # (3, 3) is the nearest round the wall
    for c in cells:
        s = CAR.start_state(problem.maze.cell_to_world(c), 0.0)
        i = tree.add(s, 0, np.zeros((1, 2)), None, 1.0)
        backbone.nn.add(backbone.features(s[None]))
        assert i == backbone.nn._n - 1
    picks = backbone.guided_nodes(np.random.default_rng(0), 200)
    assert set(picks.tolist()) == {3, 4}  # nodes at (3, 5) and (3, 3), not (1, 2) above the goal
    backbone.nn.remove(4)
    assert 4 not in backbone.guided_nodes(np.random.default_rng(1), 200)


def test_guided_trees_plan_valid_paths_on_the_u():
    problem = _u_problem()
    planner = make_planner("rrt-uniform", guide_pool=8, goal_bias=0.3)
    solved = 0
    for seed in range(10):
        r = planner.plan(problem, budget_s=5.0, seed=seed)
        if r.success:
            solved += 1
            replay = problem.propagate(problem.start[None], r.actions[None])[0]
            assert problem.is_valid(replay).all() and problem.goal_reached(replay[-1:])[0]
            assert r.params["guide_pool"] == 8
    assert solved >= 9, f"solved {solved}/10"


def test_the_policy_aims_its_goal_rows_at_the_subgoals():
    pytest.importorskip("onnxruntime")
    from planners.learning.sampler import FlowSampler

    problem = _u_problem()
    sampler = FlowSampler(robot="car", goal_bias=1.0, execute_steps=16, edge_steps=16)
    seen = []
    real = sampler.observations

    def spy(problem, states, targets, prev_actions=None):
        seen.append(np.array(targets))
        return real(problem, states, targets, prev_actions)

    sampler.observations = spy
    tree = Tree(problem.start, problem.action_dim)
    guide = GeodesicGuide(problem.maze, problem.goal, 0.1, lookahead_m=3.0)
    states = np.tile(problem.start, (3, 1))
    ctx = SampleContext(tree, np.zeros(3, dtype=np.intp), Deadline(60.0), guide)
    sampler.sample(problem, states, states, rng=np.random.default_rng(0), context=ctx)
    np.testing.assert_allclose(seen[-1], guide.subgoal(problem.robot.position(states)))
    assert not np.allclose(seen[-1], problem.goal)
    sampler.sample(problem, states, states, rng=np.random.default_rng(0),
                   context=SampleContext(tree, np.zeros(3, dtype=np.intp), Deadline(60.0)))
    np.testing.assert_allclose(seen[-1], np.broadcast_to(problem.goal, (3, 2)))  # no guide: the goal


def test_informed_sst_retires_the_nodes_that_cannot_pay_and_keeps_the_path_valid():
    """``informed=True``: the tree ends with no active node (but the root) whose cost plus the
    route's lower bound reaches the best cost, some nodes were retired for it, the path is valid
    and the history only falls; without it no node is retired that way."""
    from planners.base import resolve_robot_defaults
    from planners.sst import SSTBackbone, SSTConfig

    problem = _u_problem()
    for informed in (True, False):
        cfg = resolve_robot_defaults(SSTConfig(anytime=True, cost="duration_s", selection_radius=1.0,
                                               implementation="ditree", informed=informed), "sst", "car")
        backbone = SSTBackbone(cfg)
        r = backbone.run(problem, 3.0, 0)
        assert r.success
        replay = problem.propagate(problem.start[None], r.actions[None])[0]
        assert problem.is_valid(replay).all() and problem.goal_reached(replay[-1:])[0]
        h = np.asarray(r.cost_history)
        assert (np.diff(h[:, 1]) < 0).all()
        if not informed:
            assert "informed_retired" not in r.extra and backbone.route is None
            continue
        assert r.extra["informed_retired"] > 0
        tree = backbone.tree
        ids = np.flatnonzero(backbone.nn.alive_mask()[:tree.count])
        ids = ids[ids > 0]
        lower = tree.cost[ids] + backbone.costs_to_go(tree.states[ids])
        assert (lower < backbone.best_cost).all()
        gap = problem.goal_distance(tree.states[ids]) - problem.goal_tolerance
        straight = np.maximum(gap, 0) / CAR.max_speed
        assert (backbone.costs_to_go(tree.states[ids]) >= straight - 1e-12).all()
        one_by_one = [backbone.cost_to_go(x) for x in tree.states[ids[:50]]]   # insert's path
        np.testing.assert_allclose(one_by_one, backbone.costs_to_go(tree.states[ids[:50]]), rtol=1e-12)
    with pytest.raises(ValueError, match="informed"):
        make_planner("sst", informed="yes")


def test_sst_backbones_take_the_guide_too():
    pytest.importorskip("onnxruntime")
    problem = _u_problem()
    for params in ({}, {"guide_pool": 8, "guide_lookahead_m": 2.0}, {"informed": True}):
        r = make_planner("ditree-sst", **params).plan(problem, budget_s=2.0, seed=0)
        assert r.success, params
        assert ("informed_retired" in r.extra) == bool(params.get("informed"))
        replay = problem.propagate(problem.start[None], r.actions[None])[0]
        assert problem.is_valid(replay).all() and problem.goal_reached(replay[-1:])[0]
