"""Anytime planning: sst's and ditree-sst's cost histories, best-cost pruning, the objective, and
ditree-sst's policy shortcutting (a splice that is valid and cheaper is kept; a path it returns
re-simulates exactly)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ditree_envs.car.robot import CAR
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem, arc_length
from planners import make_planner
from planners.base import COST_METRICS, Deadline
from planners.samplers import UniformSampler

OPEN = [[1] * 7] + [[1, 0, 0, 0, 0, 0, 1] for _ in range(5)] + [[1] * 7]


@pytest.fixture(scope="module")
def open_map() -> PlanningProblem:
    maze = Maze.load(OPEN, name="open")
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world((1, 1)), 0.0),
                           maze.cell_to_world((5, 5)), CAR.goal_tolerance, name="open")


def _check_path(problem: PlanningProblem, result) -> None:
    replay = problem.propagate(problem.start[None], result.actions[None])[0]
    np.testing.assert_allclose(replay, result.states, atol=1e-9)
    assert problem.is_valid(replay).all() and problem.goal_reached(replay[-1:])[0]


def _check_history(result, budget: float) -> None:
    h = np.asarray(result.cost_history, dtype=float)
    assert result.cost_metric in COST_METRICS and h.ndim == 2 and h.shape[1] == 2 and len(h) >= 1
    assert h[0, 0] == pytest.approx(result.time_to_solution_s, abs=1e-9)
    assert (np.diff(h[:, 0]) >= 0).all() and (h[:, 0] <= budget + 0.5).all()
    assert (np.diff(h[:, 1]) < 0).all()  # only improvements are recorded
    final = result.path_duration_s if result.cost_metric == "duration_s" else result.path_length_m
    assert final <= h[-1, 1] + 1e-9  # re-simulation may only reach the goal earlier


def test_sst_first_solution_has_no_history(open_map):
    r = make_planner("sst", implementation="ditree").plan(open_map, 2.0, 0)
    assert r.success and r.cost_history == [] and r.cost_metric == ""


@pytest.mark.parametrize("cost", COST_METRICS)
def test_anytime_sst_records_each_improvement_in_its_objective(open_map, cost):
    r = make_planner("sst", implementation="ditree", anytime=True, cost=cost).plan(open_map, 1.5, 3)
    assert r.success
    _check_path(open_map, r)
    _check_history(r, 1.5)
    assert r.cost_metric == cost
    assert r.params["cost"] == cost and r.params["anytime"] is True


def test_unknown_objective_names_the_choices():
    with pytest.raises(ValueError, match="duration_s, length_m"):
        make_planner("sst", cost="energy")
    with pytest.raises(ValueError, match="duration_s, length_m"):
        make_planner("ditree-sst", cost="energy")
    with pytest.raises(ValueError, match="shortcut_share"):
        make_planner("ditree-sst", shortcut_share=1.5)


def test_best_cost_bound_is_admissible_for_the_car():
    """The duration bound divides the straight-line gap by the car's top speed from rest: no
    action sequence drives faster."""
    from ditree_envs.car import dynamics

    rng = np.random.default_rng(0)
    start = np.zeros((64, dynamics.STATE_DIM))
    acts = rng.uniform(dynamics.ACTION_LOW, dynamics.ACTION_HIGH, (64, 1, 2))
    acts = np.repeat(acts, 1500, axis=1)  # each row holds one random action for 30 s
    acts[:8, :, 0] = 10.0                 # and a few rows hold full throttle
    v = dynamics.propagate(start, acts)[..., 3]
    assert v.max() <= CAR.max_speed + 1e-9
    assert v.max() > 0.99 * CAR.max_speed


torch = pytest.importorskip("torch")


def test_ditree_sst_improves_and_returns_exact_paths(open_map):
    torch.set_num_threads(1)
    planner = make_planner("ditree-sst")
    improved = 0
    for seed in range(3):
        r = planner.plan(open_map, 2.0, seed)
        assert r.success, seed
        _check_path(open_map, r)
        _check_history(r, 2.0)
        assert r.cost_metric == "duration_s" and r.implementation == "ditree SST + flow policy"
        assert r.path_duration_s == pytest.approx(len(r.actions) * open_map.dt)
        assert r.extra["shortcut_batches"] > 0
        improved += len(r.cost_history) > 1
    assert improved >= 2  # on an open map the first path is never the best one for long
    first = make_planner("ditree-sst", anytime=False).plan(open_map, 5.0, 0)
    assert first.success and first.cost_history == [] and first.time_to_solution_s < 2.0


def test_ditree_sst_first_solution_is_ditrees(open_map):
    """Until its first solution ditree-sst grows DiTree's tree with DiTree's draws: for the same
    seed its first path is DiTree's (then SST's rules and the shortcuts take over)."""
    ditree, first, anytime = (make_planner("ditree"), make_planner("ditree-sst", anytime=False),
                              make_planner("ditree-sst"))
    for seed in range(2):
        a = ditree.plan(open_map, 5.0, seed)
        b = first.plan(open_map, 5.0, seed)
        assert a.success and b.success
        np.testing.assert_array_equal(b.actions, a.actions)
        c = anytime.plan(open_map, 2.0, seed)
        assert c.success and c.cost_history[0][1] == pytest.approx(a.path_duration_s)


class _Replay:
    """A stand-in for the policy's sampler that always proposes the given actions."""

    def __init__(self, actions: np.ndarray, edge_steps: int):
        self.actions, self.edge_steps = actions, edge_steps

    def sample(self, problem, states, targets, *, rng=None, prev_actions=None):
        return np.repeat(self.actions[None, :self.edge_steps], len(states), axis=0)


def test_shortcut_splices_out_a_detour_and_keeps_only_valid_cheaper_paths(open_map):
    """A path that waits 50 steps at the start before driving a solution: rolling the solution's
    own first actions out from any waiting state rejoins the path further along, so a splice
    saves the remaining wait; the kept path re-simulates, reaches the goal and is cheaper."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig
    from planners.tree import Tree

    solution = make_planner("sst", implementation="ditree").plan(open_map, 2.0, 0)
    assert solution.success
    wait = np.zeros((50, open_map.action_dim))  # at rest with zero rates the car stays put
    detour = np.concatenate([wait, solution.actions])
    cfg = DiTreeSSTConfig(selection_radius=0.2, pruning_radius=0.1, shortcut_batch=8, shortcut_goal_share=0.0)
    backbone = DiTreeSSTBackbone(UniformSampler(64), cfg, shortcut_sampler=_Replay(solution.actions, 32))
    backbone.reset(open_map, Tree(open_map.start, open_map.action_dim))
    cost = len(detour) * open_map.dt
    rng = np.random.default_rng(0)
    better = None
    for _ in range(20):
        better = backbone._shortcut(detour, cost, rng, Deadline(10.0))
        if better is not None:
            break
    assert better is not None
    actions, new_cost = better
    assert new_cost < cost and new_cost == pytest.approx(len(actions) * open_map.dt)
    replay = open_map.propagate(open_map.start[None], actions[None])[0]
    assert open_map.is_valid(replay).all() and open_map.goal_reached(replay[-1:])[0]
    assert backbone.shortcut_stats["shortcuts_kept"] == 1

    # a rollout into a wall is never spliced in
    into_wall = np.tile([10.0, 0.0], (64, 1))  # full throttle straight ahead, from the start's heading
    blocked = DiTreeSSTBackbone(UniformSampler(64), cfg, shortcut_sampler=_Replay(into_wall, 64))
    blocked.reset(open_map, Tree(open_map.start, open_map.action_dim))
    tight = solution.actions
    for _ in range(10):
        out = blocked._shortcut(tight, len(tight) * open_map.dt, rng, Deadline(10.0))
        if out is not None:
            assert open_map.is_valid(open_map.propagate(open_map.start[None], out[0][None])[0]).all()


class _Drive:
    """A stand-in for the policy's sampler that drives the given actions chunk by chunk: the
    c-th call since :meth:`restart` proposes chunk c to every row (zeros after the end)."""

    def __init__(self, actions: np.ndarray, edge_steps: int):
        self.actions, self.edge_steps, self.calls = actions, edge_steps, 0
        self.targets: list[np.ndarray] = []

    def restart(self) -> None:
        self.calls = 0

    def sample(self, problem, states, targets, *, rng=None, prev_actions=None):
        self.targets.append(np.asarray(targets).copy())
        chunk = np.zeros((self.edge_steps, problem.action_dim))
        part = self.actions[self.calls * self.edge_steps:(self.calls + 1) * self.edge_steps]
        chunk[:len(part)] = part
        self.calls += 1
        return np.repeat(chunk[None], len(states), axis=0)


def test_follow_drives_the_tail_anew_and_keeps_only_valid_cheaper_paths(open_map):
    """The path that waits 50 steps first: a follow rollout from a waiting state that drives the
    solution arrives sooner than the path and replaces its tail; from a moving state it does not
    arrive and is dropped. Targets lie on the path ahead, or are the goal; the kept path
    re-simulates, reaches the goal and is cheaper."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig
    from planners.tree import Tree

    solution = make_planner("sst", implementation="ditree").plan(open_map, 2.0, 0)
    assert solution.success
    detour = np.concatenate([np.zeros((50, open_map.action_dim)), solution.actions])
    cfg = DiTreeSSTConfig(selection_radius=0.2, pruning_radius=0.1, shortcut_batch=8,
                          follow_share=1.0, follow_lookahead_m=1.0)
    drive = _Drive(solution.actions, 16)
    backbone = DiTreeSSTBackbone(UniformSampler(64), cfg, shortcut_sampler=drive)
    backbone.reset(open_map, Tree(open_map.start, open_map.action_dim))
    cost = len(detour) * open_map.dt
    rng = np.random.default_rng(0)
    better = None
    for _ in range(20):
        drive.restart()
        better = backbone.improve(detour, cost, rng, Deadline(10.0))
        if better is not None:
            break
    assert better is not None and backbone.shortcut_stats["follows_kept"] == 1
    assert backbone.shortcut_stats["shortcut_batches"] == 0  # follow_share 1: no splices
    actions, new_cost = better
    assert new_cost < cost and new_cost == pytest.approx(len(actions) * open_map.dt)
    assert len(actions) <= len(detour) - 1
    replay = open_map.propagate(open_map.start[None], actions[None])[0]
    assert open_map.is_valid(replay).all() and open_map.goal_reached(replay[-1:])[0]
    path_xy = CAR.position(open_map.propagate(open_map.start[None], detour[None])[0])
    for t in drive.targets:  # every target: the goal, or a point of the path
        near = np.linalg.norm(t[:, None] - path_xy[None], axis=-1).min(axis=1) < 1e-9
        assert (near | (np.linalg.norm(t - open_map.goal, axis=-1) < 1e-9)).all()
    with pytest.raises(ValueError, match="follow_share"):
        make_planner("ditree-sst", follow_share=2.0)


def test_clone_rows_refills_a_beam_from_the_better_half_of_the_rows_level_with_the_path():
    from planners.ditree_sst import clone_rows

    alive = np.array([True, False, True, False, False, True])
    lead = np.array([5, 0, -3, 0, 0, 2])
    assert clone_rows(alive, lead, keep=3) == [(1, 0), (4, 0)]   # row 3 holds the best arrival
    assert clone_rows(np.array([True, True, True, False]), np.array([1, 3, 2, 0])) == [(3, 1)]
    two = clone_rows(np.array([True, True, True, True, False, False, False]),
                     np.array([4.0, 1.0, 3.0, 2.0, 0, 0, 0]))
    assert two == [(4, 0), (5, 2), (6, 0)]                       # the better half, in turn
    assert clone_rows(np.array([True, False]), np.array([-1, 0])) == []   # none level with the path
    assert clone_rows(np.array([True, True]), np.array([1, 2])) == []     # none stopped
    assert clone_rows(np.array([True, False]), np.array([np.nan, 0.0])) == []   # unknown lead
    assert clone_rows(np.array([True, True, False]), np.array([np.inf, 1.0, 0.0])) == [(2, 1)]


def test_a_follow_beam_replaces_stopped_rows_with_copies_of_rows_ahead(open_map):
    """The path that waits 50 steps first: rows started while it waits drive the solution ahead
    of the path's schedule, rows started while it moves fall behind or collide and, with
    ``follow_clone``, are replaced by copies of the former. The kept path is valid, cheaper and
    exactly what its actions give, and no dearer than the one the rows find alone."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig
    from planners.tree import Tree

    solution = make_planner("sst", implementation="ditree").plan(open_map, 2.0, 0)
    assert solution.success
    detour = np.concatenate([np.zeros((50, open_map.action_dim)), solution.actions])
    cost = len(detour) * open_map.dt
    kept = {}
    for clone in (False, True):
        cfg = DiTreeSSTConfig(selection_radius=0.2, pruning_radius=0.1, shortcut_batch=16,
                              follow_share=1.0, follow_lookahead_m=1.0, follow_clone=clone)
        drive = _Drive(solution.actions, 16)
        backbone = DiTreeSSTBackbone(UniformSampler(64), cfg, shortcut_sampler=drive)
        backbone.reset(open_map, Tree(open_map.start, open_map.action_dim))
        rng = np.random.default_rng(1)
        drive.restart()
        better = backbone.improve(detour, cost, rng, Deadline(10.0))
        assert (backbone.shortcut_stats["follow_clones"] > 0) == clone
        if better is not None:
            actions, new_cost = better
            assert new_cost < cost and new_cost == pytest.approx(len(actions) * open_map.dt)
            replay = open_map.propagate(open_map.start[None], actions[None])[0]
            assert open_map.is_valid(replay).all() and open_map.goal_reached(replay[-1:])[0]
            kept[clone] = new_cost
    assert True in kept and kept[True] <= kept.get(False, cost) + 1e-9
    with pytest.raises(ValueError, match="follow_clone"):
        make_planner("ditree-sst", follow_clone="often")


def test_an_improved_path_joins_the_tree_as_a_chain_of_exact_nodes(open_map):
    """With ``inject`` (the default) a kept splice enters the tree, a node every ``inject_steps``
    steps: the chain's goal node costs what the new path costs and its actions are the path's, so
    the tree can grow from the best path's states; with ``inject=False`` the tree is untouched."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig
    from planners.tree import Tree

    solution = make_planner("sst", implementation="ditree").plan(open_map, 2.0, 0)
    assert solution.success
    detour = np.concatenate([np.zeros((50, open_map.action_dim)), solution.actions])
    cost = len(detour) * open_map.dt
    for inject in (True, False):
        cfg = DiTreeSSTConfig(selection_radius=0.2, pruning_radius=0.1, shortcut_batch=8,
                              shortcut_goal_share=0.0, shortcut_share=1.0, inject=inject,
                              inject_steps=8)
        backbone = DiTreeSSTBackbone(UniformSampler(64), cfg,
                                     shortcut_sampler=_Replay(solution.actions, 32))
        tree = Tree(open_map.start, open_map.action_dim)
        backbone.reset(open_map, tree)
        backbone.best_cost = cost
        rng, deadline = np.random.default_rng(0), Deadline(10.0)
        better = None
        for _ in range(20):
            better = backbone.improve(detour, cost, rng, deadline)
            if better is not None:
                break
        assert better is not None
        actions, new_cost = better
        if not inject:
            assert len(tree) == 1 and backbone.shortcut_stats["nodes_injected"] == 0
            continue
        n = backbone.shortcut_stats["nodes_injected"]
        # the steps still waiting at the start are the root's witness's: one edge spans them
        assert 0.5 * len(actions) / 8 < n <= -(-len(actions) // 8) and len(tree) == 1 + n
        end = tree.count - 1
        assert tree.edge_actions[1].shape[0] > 8 and tree.parent[1] == 0
        assert tree.cost[end] == pytest.approx(new_cost)
        np.testing.assert_array_equal(tree.path_actions(end), actions)
        replay = open_map.propagate(open_map.start[None], actions[None])[0]
        np.testing.assert_allclose(tree.states[end], replay[-1], atol=1e-12)
        assert all(backbone.nn.alive(i) for i in range(1, tree.count))  # the chain is active


def test_guided_follows_aim_at_the_map_heuristics_subgoals(open_map):
    """With ``follow_guide_share=1`` every follow rollout aims at the map heuristic's subgoal
    from where it stands (not at the path), and a kept tail is valid and cheaper; without the
    heuristic's lookahead the setting is refused by name."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig
    from planners.tree import Tree

    solution = make_planner("ditree").plan(open_map, 5.0, 0)
    assert solution.success
    detour = np.concatenate([np.zeros((50, open_map.action_dim)), solution.actions])
    cfg = DiTreeSSTConfig(selection_radius=0.2, pruning_radius=0.1, shortcut_batch=8,
                          follow_share=1.0, follow_lookahead_m=1.0, follow_guide_share=1.0,
                          guide_lookahead_m=0.5, inject=False)
    drive = _Drive(solution.actions, 16)
    backbone = DiTreeSSTBackbone(UniformSampler(64), cfg, shortcut_sampler=drive)
    backbone.reset(open_map, Tree(open_map.start, open_map.action_dim))
    assert backbone.guide is not None
    cost = len(detour) * open_map.dt
    rng, deadline = np.random.default_rng(0), Deadline(10.0)
    kept = None
    for _ in range(10):
        drive.restart()
        out = backbone.improve(detour, cost, rng, deadline)
        if out is not None:
            kept = out
            break
    assert backbone.shortcut_stats["guided_follows"] >= 1
    guide = backbone.guide
    for t in drive.targets:  # each one is the subgoal of some position: a grid point or the goal
        on_grid = np.linalg.norm(t[:, None] - guide.xy[None], axis=-1).min(axis=1) < 1e-9
        assert (on_grid | (np.linalg.norm(t - open_map.goal, axis=-1) < 1e-9)).all()
    assert kept is not None
    actions, new_cost = kept
    assert new_cost < cost and backbone.shortcut_stats["follows_kept"] == 1
    replay = open_map.propagate(open_map.start[None], actions[None])[0]
    assert open_map.is_valid(replay).all() and open_map.goal_reached(replay[-1:])[0]
    with pytest.raises(ValueError, match="follow_guide_share"):
        DiTreeSSTBackbone(UniformSampler(64), DiTreeSSTConfig(
            selection_radius=0.2, pruning_radius=0.1, follow_guide_share=0.5), shortcut_sampler=drive)


class _OffsetDrive(_Drive):
    """:class:`_Drive` with ``sample_edges``, which adds each row's ``action_offset`` (recorded)."""

    def __init__(self, actions: np.ndarray, edge_steps: int):
        super().__init__(actions, edge_steps)
        self.offsets: list[np.ndarray] = []

    def sample_edges(self, problem, states, targets, *, rng=None, prev_actions=None, action_offset=None):
        from planners.samplers import Edges

        actions = self.sample(problem, states, targets, rng=rng, prev_actions=prev_actions)
        if action_offset is not None:
            self.offsets.append(np.asarray(action_offset).copy())
            actions = np.clip(actions + action_offset[:, None], problem.action_low, problem.action_high)
        return Edges(actions)


def test_follow_rows_drive_with_a_uniform_share_of_the_action_offset(open_map):
    """``follow_action_offset=[0.05, 0]``: every follow row drives the policy's actions plus a
    constant throttle-rate offset, a uniform fraction of 5 % of its range, the same for the whole
    row; the steering rate is untouched. With an offset small enough for the rows to drive the
    solution still, a kept path is valid and cheaper. Without the setting no offset reaches the
    sampler; a list of the wrong length or values is refused by name."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig
    from planners.tree import Tree

    solution = make_planner("sst", implementation="ditree").plan(open_map, 2.0, 0)
    assert solution.success
    detour = np.concatenate([np.zeros((50, open_map.action_dim)), solution.actions])
    cost = len(detour) * open_map.dt
    for off in ([0.05, 0.0], [1e-4, 0.0], None):
        cfg = DiTreeSSTConfig(selection_radius=0.2, pruning_radius=0.1, shortcut_batch=32,
                              follow_share=1.0, follow_lookahead_m=1.0, follow_action_offset=off)
        drive = _OffsetDrive(solution.actions, 16)
        backbone = DiTreeSSTBackbone(UniformSampler(64), cfg, shortcut_sampler=drive)
        backbone.reset(open_map, Tree(open_map.start, open_map.action_dim))
        rng, kept = np.random.default_rng(0), None
        for _ in range(10):
            drive.restart()
            kept = backbone.improve(detour, cost, rng, Deadline(10.0)) or kept
        if off is None:
            assert drive.offsets == []
            continue
        assert drive.offsets
        first = drive.offsets[0]
        width = off[0] * (open_map.action_high[0] - open_map.action_low[0])
        assert first.shape == (32, 2) and (first[:, 1] == 0).all()
        assert (first[:, 0] >= 0).all() and (first[:, 0] <= width).all() and first[:, 0].std() > 0.1 * width
        for later in drive.offsets[1:]:   # a row keeps its offset from edge to edge within a batch
            assert np.isin(later[:, 0], np.concatenate([o[:, 0] for o in drive.offsets])).all()
        if off[0] > 0.01:
            continue   # 1 /s more throttle rate drives off the solution's line: nothing need arrive
        assert kept is not None
        actions, new_cost = kept
        assert new_cost < cost
        replay = open_map.propagate(open_map.start[None], actions[None])[0]
        assert open_map.is_valid(replay).all() and open_map.goal_reached(replay[-1:])[0]
    with pytest.raises(ValueError, match="follow_action_offset"):
        make_planner("ditree-sst", follow_action_offset=[2.0, 0.0])
    with pytest.raises(ValueError, match="follow_action_offset"):
        make_planner("ditree-sst", follow_action_offset="fast")
    bad = DiTreeSSTBackbone(UniformSampler(64), DiTreeSSTConfig(
        selection_radius=0.2, pruning_radius=0.1, follow_action_offset=[0.05]), shortcut_sampler=drive)
    with pytest.raises(ValueError, match="follow_action_offset has 1 entries"):
        bad.reset(open_map, Tree(open_map.start, open_map.action_dim))


def test_shortcut_and_sst_checkpoints_give_rollouts_and_tree_their_own_policy(open_map, tmp_path):
    """``shortcut_checkpoint``: the shortcut and follow rollouts drive a policy of their own (here
    the shipped one-maze flow), the tree keeps its sampler; ``sst_checkpoint``: the tree's policy
    expansions after the switch drive it, and the next plan starts with the tree's sampler
    again. The plans' paths stay exact. A file that is not there, or a checkpoint of another
    robot, is refused by name."""
    import torch

    from planners.learning.sampler import default_checkpoint
    from planners.tree import Tree

    torch.set_num_threads(1)
    planner = make_planner("ditree-sst", shortcut_checkpoint="flow-onemaze", follow_share=0.5)
    r = planner.plan(open_map, 1.5, 0)
    assert r.success and r.extra["shortcut_batches"] > 0
    _check_path(open_map, r)
    rollout = planner._backbone("car").shortcut_sampler.policy
    tree = planner.policy("car")
    assert rollout is not tree and Path(rollout.checkpoint.path) == default_checkpoint("car", "flow-onemaze")
    assert Path(tree.checkpoint.path) != Path(rollout.checkpoint.path)
    assert make_planner("ditree-sst")._backbone("car").shortcut_sampler.policy is not rollout
    # sst_checkpoint: the tree's policy expansions after the switch drive that policy
    planner = make_planner("ditree-sst", sst_checkpoint="flow-onemaze", uniform_share=0.5)
    backbone = planner._backbone("car")
    r = planner.plan(open_map, 1.0, 1)
    assert r.success and backbone.sst_on
    _check_path(open_map, r)
    assert backbone.mixture.first is backbone.sst_sampler
    assert Path(backbone.sst_sampler.policy.checkpoint.path) == default_checkpoint("car", "flow-onemaze")
    assert backbone.shortcut_sampler.policy is planner.policy("car")   # the shortcuts keep the tree's
    backbone.reset(open_map, Tree(open_map.start, open_map.action_dim))
    assert backbone.mixture.first is backbone.tree_sampler and not backbone.sst_on
    for name in ("shortcut_checkpoint", "sst_checkpoint"):
        with pytest.raises(ValueError, match=f"{name} .* is not a file"):
            make_planner("ditree-sst", **{name: str(tmp_path / "none.pt")})
    with pytest.raises(Exception, match="robot 'ant'"):
        make_planner("ditree-sst", shortcut_checkpoint=str(default_checkpoint("ant")))._backbone("car")


def test_path_waste_is_where_the_path_is_slower_than_its_average_pace():
    """A path that makes even progress except for a stretch where it stands still: the waste is
    positive from a lookahead before the stretch to its end and 0 after it; an evenly paced path
    wastes nothing; unknown cost-to-go counts as the average pace."""
    from planners.ditree_sst import path_waste

    to_go = np.concatenate([np.linspace(10.0, 8.0, 21), np.full(20, 8.0), np.linspace(8.0, 0.0, 81)[1:]])
    arc = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(to_go)))])   # driven where it makes progress
    w = path_waste(to_go, arc, lookahead_m=0.5)
    assert w.shape == to_go.shape and (w >= 0).all()
    assert (w[15:39] > 0).all() and 15 <= int(np.argmax(w)) <= 20   # from 0.5 m ahead of the stop
    assert (w[:10] == 0).all() and (w[40:] == 0).all()              # (5 steps) to its end
    even = np.linspace(5.0, 0.0, 51)
    np.testing.assert_allclose(path_waste(even, 5.0 - even, 1.0), 0.0, atol=1e-9)
    holes = to_go.copy()
    holes[60] = np.inf
    assert np.isfinite(path_waste(holes, arc, 0.5)).all()
    assert (path_waste(np.zeros(5), np.zeros(5), 1.0) == 0).all()   # no progress at all: no waste


def test_waste_drawn_follow_starts_lie_where_the_path_is_slow(open_map):
    """With ``follow_waste_share=1`` every row of a follow batch starts where the path (a
    wandering SST path that first waits 50 steps) wastes time against the map heuristic, the
    more wasteful states the more often; with 0.5 the other half are uniform; without the
    heuristic the setting is refused by name."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig, path_waste
    from planners.tree import Tree

    solution = make_planner("sst", implementation="ditree").plan(open_map, 2.0, 0)
    assert solution.success
    detour = np.concatenate([np.zeros((50, open_map.action_dim)), solution.actions])
    cfg = DiTreeSSTConfig(selection_radius=0.2, pruning_radius=0.1, shortcut_batch=64,
                          follow_share=1.0, follow_lookahead_m=1.0, follow_waste_share=1.0,
                          guide_pool=4, inject=False)
    backbone = DiTreeSSTBackbone(UniformSampler(64), cfg, shortcut_sampler=_Drive(solution.actions, 16))
    backbone.reset(open_map, Tree(open_map.start, open_map.action_dim))
    path = backbone._path_states(detour)
    xy = CAR.position(path)
    arc = arc_length(xy)
    rng = np.random.default_rng(0)
    to_go = backbone.guide.cost_to_go(xy)
    starts = backbone._follow_starts(to_go, arc, len(detour), 64, 1.0, rng)
    waste = path_waste(to_go, arc, 1.0)
    assert starts.shape == (64,) and (waste[starts] > 0).all()
    assert backbone.shortcut_stats["waste_starts"] == 64
    assert waste[starts].mean() > 1.2 * waste[:len(detour) - 1].mean()   # drawn by the waste
    half = DiTreeSSTBackbone(UniformSampler(64), DiTreeSSTConfig(
        selection_radius=0.2, pruning_radius=0.1, follow_share=1.0, follow_lookahead_m=1.0,
        follow_waste_share=0.5, guide_pool=4), shortcut_sampler=_Drive(solution.actions, 16))
    half.reset(open_map, Tree(open_map.start, open_map.action_dim))
    mixed = half._follow_starts(to_go, arc, len(detour), 64, 1.0, rng)
    assert (waste[mixed[:32]] > 0).all() and (mixed[32:] >= 50).any()   # the other half: uniform
    with pytest.raises(ValueError, match="follow_waste_share"):
        DiTreeSSTBackbone(UniformSampler(64), DiTreeSSTConfig(
            selection_radius=0.2, pruning_radius=0.1, follow_waste_share=0.5),
            shortcut_sampler=_Drive(solution.actions, 16))


def test_sst_restart_grows_a_new_tree_from_the_root(open_map):
    """With ``sst_restart`` the switch retires every node but the root (none is selectable
    afterwards), and the search still improves on the first path and returns exact paths."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig
    from planners.tree import Tree

    tree = Tree(open_map.start, open_map.action_dim)
    backbone = DiTreeSSTBackbone(UniformSampler(64), DiTreeSSTConfig(
        selection_radius=0.2, pruning_radius=0.1, sst_restart=True), shortcut_sampler=None)
    backbone.reset(open_map, tree)
    edge = open_map.propagate(open_map.start[None], np.tile([1.0, 0.0], (16, 1))[None])[0]
    for k in range(3):  # a chain of three nodes grown before the switch
        backbone.insert(k, np.tile([1.0, 0.0], (16, 1)), edge[1:], 0.3, False)
    assert [backbone.nn.alive(i) for i in range(4)] == [True] * 4
    backbone.switch_to_sst()
    assert [backbone.nn.alive(i) for i in range(4)] == [True, False, False, False]
    assert backbone.rep == [0]
    r = make_planner("ditree-sst", sst_restart=True).plan(open_map, 2.0, 0)
    assert r.success
    _check_path(open_map, r)
    _check_history(r, 2.0)


def test_time_share_is_a_ledger_that_halves_after_misses_and_restores():
    """The shortcut pass's time ledger: with a fixed share it runs while its time is within the
    share of the time passed; with ``patience`` the share halves after that many fruitless runs
    in a row, never below 1/16 of its start, and a kept path brings the start share back."""
    from planners.ditree_sst import TimeShare

    fixed = TimeShare(0.25)
    assert fixed.may_run(10.0)             # the first call starts the clock
    fixed.ran(1.0, kept=False)
    assert not fixed.may_run(12.0)          # 1 s spent of 0.25 * 2 s allowed
    assert fixed.may_run(14.0)              # 1 s of 1 s
    for _ in range(50):
        fixed.ran(0.0, kept=False)
    assert fixed.share == 0.25 and fixed.halvings == 0

    ledger = TimeShare(0.4, patience=2)
    ledger.may_run(0.0)
    ledger.ran(0.1, kept=False)
    assert ledger.share == 0.4
    ledger.ran(0.1, kept=False)
    assert ledger.share == pytest.approx(0.2) and ledger.halvings == 1
    for _ in range(20):
        ledger.ran(0.0, kept=False)
    assert ledger.share == pytest.approx(0.4 / 16) and ledger.halvings == 4
    ledger.ran(0.0, kept=True)
    assert ledger.share == 0.4 and ledger.misses == 0
    ledger.ran(0.0, kept=False)
    ledger.restore()                        # the tree found a cheaper path
    assert ledger.misses == 0


def test_shortcut_patience_hands_time_back_to_the_tree(open_map):
    """With a patience of one fruitless batch the share halves during the run (counted in
    ``extra``), and the returned path is still exact and the history only falls."""
    r = make_planner("ditree-sst", shortcut_patience=1, shortcut_share=0.5).plan(open_map, 2.0, 0)
    assert r.success and r.extra["share_halvings"] >= 1
    batches = sum(r.extra[k] for k in ("shortcut_batches", "follow_batches", "optimise_batches"))
    assert batches > r.extra["share_halvings"]   # every batch of the pass, optimisations too
    _check_path(open_map, r)
    _check_history(r, 2.0)
    with pytest.raises(ValueError, match="shortcut_patience"):
        make_planner("ditree-sst", shortcut_patience=-1)


def test_perturbing_the_paths_own_actions_finds_a_sooner_valid_path(open_map):
    """``perturb_share=1``: every batch offsets windows of the best path's actions and keeps the
    cheapest copy that reaches the goal sooner and stays valid, re-simulated from the start; DiTree's
    first path gets cheaper, and the stats count the batches."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig
    from planners.tree import Tree

    solution = make_planner("ditree").plan(open_map, 5.0, 0)
    assert solution.success
    cfg = DiTreeSSTConfig(selection_radius=0.2, pruning_radius=0.1, perturb_share=1.0,
                          perturb_batch=64, shortcut_share=1.0, inject=False)
    backbone = DiTreeSSTBackbone(UniformSampler(64), cfg, shortcut_sampler=_Replay(solution.actions, 16))
    backbone.reset(open_map, Tree(open_map.start, open_map.action_dim))
    actions, cost = solution.actions, len(solution.actions) * open_map.dt
    rng, deadline = np.random.default_rng(0), Deadline(10.0)
    for _ in range(30):
        out = backbone.improve(actions, cost, rng, deadline)
        if out is not None:
            assert out[1] < cost
            actions, cost = out
    stats = backbone.shortcut_stats
    assert stats["perturb_batches"] == 30 and stats["shortcut_batches"] == stats["follow_batches"] == 0
    assert stats["perturbs_kept"] >= 1 and cost < len(solution.actions) * open_map.dt
    replay = open_map.propagate(open_map.start[None], actions[None])[0]
    assert open_map.is_valid(replay).all() and open_map.goal_reached(replay[-1:])[0]
    assert not open_map.goal_reached(replay[:-1]).any()      # cut at its first goal state
    assert cost == pytest.approx(len(actions) * open_map.dt)
    lo, hi = open_map.action_low, open_map.action_high
    assert ((actions >= lo) & (actions <= hi)).all()
    with pytest.raises(ValueError, match="perturb_share"):
        DiTreeSSTConfig(perturb_share=1.5)


def test_perturbations_wait_until_the_policys_batches_stop_paying(open_map):
    """``perturb_patience=N``: a batch is the policy's while fewer than N batches in a row have
    kept nothing, and a perturbation (``perturb_share=1``) once N have."""
    from planners.ditree_sst import DiTreeSSTBackbone, DiTreeSSTConfig
    from planners.tree import Tree

    solution = make_planner("ditree").plan(open_map, 5.0, 0)
    cfg = DiTreeSSTConfig(selection_radius=0.2, pruning_radius=0.1, perturb_share=1.0,
                          perturb_patience=3, shortcut_share=1.0, inject=False)
    swerve = np.tile(open_map.action_high * np.array([0.0, 1.0]), (16, 1))  # full steering rate
    backbone = DiTreeSSTBackbone(UniformSampler(64), cfg, shortcut_sampler=_Replay(swerve, 16))
    backbone.reset(open_map, Tree(open_map.start, open_map.action_dim))
    actions, cost = solution.actions, len(solution.actions) * open_map.dt
    rng, deadline = np.random.default_rng(0), Deadline(10.0)
    seen = []
    for _ in range(12):
        misses, before = backbone.time_share.misses, backbone.shortcut_stats["perturb_batches"]
        out = backbone.improve(actions, cost, rng, deadline)
        seen.append((misses, backbone.shortcut_stats["perturb_batches"] > before))
        if out is not None:
            actions, cost = out
    assert all(perturbed == (misses >= 3) for misses, perturbed in seen), seen
    assert seen[0] == (0, False) and any(perturbed for _, perturbed in seen), seen
