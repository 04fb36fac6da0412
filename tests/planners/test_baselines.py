"""The baselines rrt, sst and rrt-uniform: statistical success on a tiny open map, paths that
re-simulate exactly, budgets that hold, and the backbone's extension points."""

from __future__ import annotations

import time

import numpy as np
import pytest

from ditree_envs.car.robot import CAR
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem
from planners import PlanResult, make_planner, planner_names
from planners.base import PHASES
from planners.samplers import UniformSampler
from planners.tree import BackboneConfig, RRTBackbone

pytest.importorskip("ompl")

SEEDS = range(12)
BUDGET = 1.0


def _problem(grid, start_cell, goal_cell, heading=0.0) -> PlanningProblem:
    maze = Maze.load(grid, cell_size=1.0, name="tiny")
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world(start_cell), heading),
                           maze.cell_to_world(goal_cell), CAR.goal_tolerance, name="tiny")


OPEN_5x5 = [[1, 1, 1, 1, 1],
            [1, 0, 0, 0, 1],
            [1, 0, 0, 0, 1],
            [1, 0, 0, 0, 1],
            [1, 1, 1, 1, 1]]


@pytest.fixture(scope="module")
def tiny() -> PlanningProblem:
    return _problem(OPEN_5x5, (1, 1), (3, 3))


def check_result(problem: PlanningProblem, res: PlanResult, budget: float) -> None:
    """The fields every planner must fill, and a path the validator would accept."""
    assert isinstance(res, PlanResult)
    assert res.implementation
    assert isinstance(res.params, dict) and res.params
    assert set(res.time_split) <= set(PHASES)
    assert res.tree_size >= 1 and res.iterations >= 0
    if res.tree is not None:
        assert res.tree.ndim == 3 and res.tree.shape[1:] == (2, 2)
    if not res.success:
        assert len(res.states) == 0 and len(res.actions) == 0
        return
    T = len(res.actions)
    assert res.actions.shape == (T, problem.action_dim) and T >= 1
    assert res.states.shape == (T + 1, problem.state_dim)
    assert 0.0 < res.time_to_solution_s <= budget + 0.1
    np.testing.assert_array_equal(res.states[0], problem.start)
    sim = problem.propagate(problem.start[None], res.actions[None])[0]
    np.testing.assert_allclose(sim, res.states, rtol=0, atol=1e-9)
    assert problem.is_valid(sim).all()
    assert problem.goal_reached(sim[-1:])[0]
    assert not problem.goal_reached(sim[:-1]).any()  # cut at the first goal state
    assert np.all(res.actions >= problem.action_low) and np.all(res.actions <= problem.action_high)


@pytest.mark.parametrize("name", ["rrt", "sst", "rrt-uniform"])
def test_solves_tiny_open_map_in_90_percent_of_seeds(tiny, name):
    wins = 0
    for seed in SEEDS:
        res = make_planner(name).plan(tiny, BUDGET, seed)
        check_result(tiny, res, BUDGET)
        wins += res.success
    assert wins >= 0.9 * len(SEEDS), f"{name}: {wins}/{len(SEEDS)}"


@pytest.mark.parametrize("name", ["rrt", "sst", "rrt-uniform"])
def test_same_seed_same_path(tiny, name):
    a = make_planner(name).plan(tiny, BUDGET, 3)
    b = make_planner(name).plan(tiny, BUDGET, 3)
    assert a.success and b.success
    np.testing.assert_array_equal(a.actions, b.actions)


@pytest.mark.parametrize("name", ["rrt", "sst", "rrt-uniform"])
def test_unreachable_goal_fails_within_budget(name):
    walled = [[1, 1, 1, 1, 1, 1, 1],
              [1, 0, 0, 1, 0, 1, 1],
              [1, 0, 0, 1, 1, 1, 1],
              [1, 1, 1, 1, 1, 1, 1]]
    problem = _problem(walled, (1, 1), (1, 4))
    t0 = time.perf_counter()
    res = make_planner(name).plan(problem, 0.5, 0)
    assert time.perf_counter() - t0 < 0.5 + 0.5
    assert not res.success and np.isnan(res.time_to_solution_s)
    check_result(problem, res, 0.5)


def test_registry_and_implementations(tiny):
    assert {"rrt", "sst", "rrt-uniform"} <= set(planner_names())
    assert "control.RRT" in make_planner("rrt").plan(tiny, BUDGET, 0).implementation
    sst = make_planner("sst").plan(tiny, BUDGET, 0).implementation
    assert "ditree SST" in sst or "control.SST" in sst
    with pytest.raises(TypeError):
        make_planner("rrt", no_such_parameter=1)


def test_sst_prunes_and_anytime_improves(tiny):
    first = make_planner("sst", implementation="ditree").plan(tiny, 1.0, 1)
    best = make_planner("sst", implementation="ditree", anytime=True).plan(tiny, 1.0, 1)
    assert first.success and best.success
    for res in (first, best):  # the cost compared below is the returned path's length
        length = np.linalg.norm(np.diff(res.states[:, :2], axis=0), axis=1).sum()
        assert res.extra["solution_cost"] == pytest.approx(length, rel=1e-9)
        assert len(res.tree) == res.tree_size - 1  # one edge into every live node but the root
    assert best.extra["nodes_added"] > best.tree_size          # dominated nodes were deleted
    assert best.extra["solution_cost"] <= first.extra["solution_cost"] + 1e-9
    assert best.time_to_solution_s == pytest.approx(first.time_to_solution_s, abs=0.3)


def test_rrt_options(tiny):
    for params in ({"state_space": "compound"}, {"intermediate_states": True},
                   {"min_steps": 1, "max_steps": 16, "goal_bias": 0.2}):
        res = make_planner("rrt", **params).plan(tiny, 2.0, 0)
        assert res.success, params
        check_result(tiny, res, 2.0)
        assert res.params["state_space"] == params.get("state_space", "realvector")


def test_ompl_runner_first_goal_hit_stop(tiny):
    """The code path OMPL's SST takes (stop at the first goal hit), exercised with oc.RRT."""
    from planners.ompl_rrt import OMPLRRTConfig, solve_with_ompl
    res = solve_with_ompl(tiny, 2.0, 0, OMPLRRTConfig(), lambda oc, si: oc.RRT(si), "control.RRT",
                          stop_at_first_goal_hit=True)
    assert res.success
    check_result(tiny, res, 2.0)


class _CarWithoutHooks:
    """The car, minus the scalar hooks: OMPL must fall back to batched calls."""

    def __init__(self):
        self._car = CAR
        self.name = "car-batched"

    def __getattr__(self, k):
        if k in ("collides_scalar", "scalar_hooks"):
            raise AttributeError(k)
        return getattr(self._car, k)


def test_robot_without_scalar_hooks_uses_batched_fallback():
    robot = _CarWithoutHooks()
    maze = Maze.load(OPEN_5x5, name="tiny")
    problem = PlanningProblem(robot, maze, CAR.start_state(maze.cell_to_world((1, 1))),
                              maze.cell_to_world((3, 3)), CAR.goal_tolerance)
    res = make_planner("rrt").plan(problem, 3.0, 0)
    assert res.success and "batched-B1" in res.implementation
    check_result(problem, res, 3.0)


class _ShortRandomSampler:
    """A sampler returning per-row edge lengths, and checking the context it is given."""

    def __init__(self):
        self.inner = UniformSampler(horizon=32, hold=8)
        self.calls = 0

    def sample(self, problem, states, targets, *, rng, context=None):
        assert context is not None and len(context.nodes) == len(states)
        np.testing.assert_array_equal(context.tree.states[context.nodes], states)
        assert targets.shape == states.shape
        self.calls += 1
        return self.inner.sample(problem, states, targets, rng=rng), rng.integers(4, 33, len(states))


@pytest.mark.parametrize("keep_prefix", [False, True])
def test_backbone_with_custom_sampler(tiny, keep_prefix):
    sampler = _ShortRandomSampler()
    cfg = BackboneConfig(batch_size=4, keep_valid_prefix=keep_prefix, min_prefix_steps=4,
                         heading_weight=0.3, store_edge_states=True)
    res = RRTBackbone(sampler, cfg).run(tiny, 2.0, 0)
    assert sampler.calls > 0 and res.success
    check_result(tiny, res, 2.0)
    assert res.params["keep_valid_prefix"] is keep_prefix


class _CountingCar:
    """The car, counting its propagate calls."""

    def __init__(self):
        self.calls = 0

    def propagate(self, states, actions):
        self.calls += 1
        return CAR.propagate(states, actions)

    def __getattr__(self, k):
        return getattr(CAR, k)


class _SimulatingSampler:
    """A sampler that simulates its edges itself and hands them over (``sample_edges``)."""

    def __init__(self, wrong_shape: bool = False):
        self.inner = UniformSampler(horizon=32, hold=8)
        self.wrong_shape = wrong_shape

    def sample(self, problem, states, targets, *, rng, context=None):
        return self.inner.sample(problem, states, targets, rng=rng)

    def sample_edges(self, problem, states, targets, *, rng, context=None):
        from planners.samplers import Edges

        actions = self.sample(problem, states, targets, rng=rng)
        traj = CAR.propagate(states, actions)  # not through the problem: not counted
        return Edges(actions, states=traj[:, :-1] if self.wrong_shape else traj)


def test_the_tree_uses_the_states_a_sampler_simulated():
    import dataclasses

    problem = _problem(OPEN_5x5, (1, 1), (3, 3))
    counted = dataclasses.replace(problem, robot=_CountingCar())
    cfg = BackboneConfig(batch_size=4)
    res = RRTBackbone(_SimulatingSampler(), cfg).run(counted, 5.0, 1)
    assert res.success and res.iterations > 4
    assert counted.robot.calls == 1   # finish_path's re-simulation only: no edge was simulated twice
    check_result(problem, res, 5.0)
    uniform = RRTBackbone(UniformSampler(horizon=32, hold=8), cfg).run(problem, 5.0, 1)
    np.testing.assert_array_equal(res.actions, uniform.actions)   # the same search, the same path
    with pytest.raises(ValueError, match="_SimulatingSampler.sample_edges returned states of shape"):
        RRTBackbone(_SimulatingSampler(wrong_shape=True), cfg).run(problem, 5.0, 1)


def test_uniform_sampler_shapes_and_hold(tiny):
    rng = np.random.default_rng(0)
    s = np.tile(tiny.start, (5, 1))
    a = UniformSampler(horizon=10, hold=4).sample(tiny, s, s, rng=rng)
    assert a.shape == (5, 10, 2)
    assert (a[:, 0] == a[:, 3]).all() and (a[:, 4] == a[:, 7]).all() and (a[:, 8] == a[:, 9]).all()
    assert (a >= tiny.action_low).all() and (a <= tiny.action_high).all()
    a, n = UniformSampler(horizon=10, hold=10, min_steps=3).sample(tiny, s, s, rng=rng)
    assert a.shape == (5, 10, 2) and ((n >= 3) & (n <= 10)).all()


def test_settings_per_robot_and_user_values_win():
    from planners.base import resolve_robot_defaults
    from planners.ditree import DiTreeConfig
    from planners.ompl_rrt import OMPLRRTConfig
    from planners.sst import SSTConfig

    ant = resolve_robot_defaults(OMPLRRTConfig(), "rrt", "ant")
    assert (ant.min_steps, ant.max_steps) == (2, 20)
    car = resolve_robot_defaults(OMPLRRTConfig(max_steps=32), "rrt", "car")
    assert (car.min_steps, car.max_steps) == (8, 32)
    own = resolve_robot_defaults(SSTConfig(selection_radius=0.0), "sst", "my-robot")
    assert own.selection_radius == 0.0 and own.pruning_radius == 0.1 and own.max_steps == 64
    d = resolve_robot_defaults(DiTreeConfig(keep_valid_prefix=False), "ditree", "ant")
    assert d.keep_valid_prefix is False and d.execute_steps == 4 and d.edge_steps == 32
    with pytest.raises(ValueError, match="min_steps"):
        make_planner("rrt", min_steps=30, max_steps=20)


def test_results_record_the_resolved_settings(tiny):
    res = make_planner("rrt").plan(tiny, 1.0, 0)
    assert (res.params["min_steps"], res.params["max_steps"]) == (8, 64)


def test_nodes_with_repeated_dropped_expansions_are_retired(tiny):
    """``max_failures``: a node is retired from selection after that many dropped expansions; it
    stays in the tree, and the root is never retired."""
    backbone = RRTBackbone(UniformSampler(64, hold=8), BackboneConfig(max_failures=2))
    from planners.tree import Tree
    tree = Tree(tiny.start, tiny.action_dim)
    backbone.reset(tiny, tree)
    child = backbone.insert(0, np.zeros((1, 2)), tiny.start[None] + 0.1, 0.1, False)
    for node in (0, child):
        backbone.record_failure(node)
        assert backbone.nn.alive(node)
    for _ in range(3):
        backbone.record_failure(0)
        backbone.record_failure(child)
    assert backbone.nn.alive(0) and not backbone.nn.alive(child)
    assert tree.alive[child] and tree.failures[child] == 4 and backbone.retired == 1
    assert (backbone.select(backbone.features(tree.states[child:child + 1])) == 0).all()

    # in a search: long uniform edges in a 3 x 3 room often hit a wall
    for limit in (0, 2):
        res = RRTBackbone(UniformSampler(64, hold=8), BackboneConfig(max_failures=limit)).run(tiny, 1.0, 3)
        assert res.extra["expansions_dropped"] > 0
        assert (res.extra["nodes_retired"] > 0) == (limit > 0)
        if res.success:
            check_result(tiny, res, 1.0)


def test_a_user_value_equal_to_zero_is_not_a_robot_default():
    """A per-robot field is unset only at its declared default: DiTree's ``max_failures`` is None
    (the robot's default, car 2), so a user's 0 ("never retire") stands."""
    from planners.base import resolve_robot_defaults
    from planners.ditree import DiTreeConfig

    assert resolve_robot_defaults(DiTreeConfig(), "ditree", "car").max_failures == 2
    assert resolve_robot_defaults(DiTreeConfig(max_failures=0), "ditree", "car").max_failures == 0
    assert resolve_robot_defaults(DiTreeConfig(), "ditree", "ant").max_failures == 0


@pytest.mark.parametrize("state_space,weight", [("realvector", 0.25), ("realvector", 0.3),
                                                ("compound", 0.3)])
def test_ompl_state_layout_reads_back_exactly(state_space, weight):
    """The OMPL state keeps the robot state bit for bit (a scaled copy read back is off by an ulp
    for about one value in ten, enough to break the re-simulation of an ant path), and the metric
    is the weighted one."""
    from ompl import base as ob

    from planners.ompl_rrt import OMPLRRTConfig, _Layout

    n = 29
    rng = np.random.default_rng(0)
    lo, hi = -10 * np.ones(n), 10 * np.ones(n)
    cfg = OMPLRRTConfig(state_space=state_space, heading_weight=weight, other_weight=weight)
    layout = _Layout(ob, cfg, n, (), lo, hi)
    assert layout.exact_copy == (state_space == "compound" or weight == 0.3)
    a, b = layout.space.allocState(), layout.space.allocState()
    for _ in range(200):
        x, y = rng.normal(size=n) * 3, rng.normal(size=n) * 3
        layout.write(a, x.tolist())
        layout.write(b, y.tolist())
        assert layout.read(a) == x.tolist()
    if state_space == "realvector":
        d = np.linalg.norm(np.asarray(layout.weights) * (x - y))
        assert layout.space.distance(a, b) == pytest.approx(d, rel=1e-9)


def test_max_failures_must_not_be_negative(tiny):
    with pytest.raises(ValueError, match="max_failures"):
        make_planner("ditree", max_failures=-1).plan(tiny, 0.5, 0)


@pytest.mark.parametrize("name", ["rrt-uniform", "sst", "rrt"])
def test_margin_keeps_every_planned_state_clear_of_the_walls(tiny, name):
    # the tiny map's cells are 1 m; the car's discs are 0.1 m: 0.1 m more is room to spare
    margin = 0.1
    solved = 0
    for seed in range(4):
        res = make_planner(name, margin=margin).plan(tiny, 5.0, seed)
        assert res.params["margin"] == margin
        if res.success:
            solved += 1
            assert float(tiny.clearance(res.states).min()) > margin
            assert tiny.is_valid(res.states).all()  # the true footprint, as the validator checks
    assert solved >= 3


def test_margin_problem_checks_and_validity():
    problem = _problem(OPEN_5x5, (1, 1), (3, 3))
    assert problem.with_margin(0.0) is problem and problem.margin == 0.0
    clear = float(problem.clearance(problem.start[None])[0])  # 0.5 - 0.1 m from the corner cell's walls
    # a start inside the margin (a replan from a robot that drifted): half its own clearance
    inside = problem.with_margin(clear + 0.01)
    assert inside.margin == clear + 0.01 and inside.effective_margin == pytest.approx(clear / 2)
    assert problem.with_margin(clear - 0.01).effective_margin == clear - 0.01
    for bad in (-0.1, float("nan"), 0.5):
        with pytest.raises(ValueError, match="margin must be in"):
            problem.with_margin(bad)
    with_margin = problem.with_margin(0.2)
    assert problem.margin == 0.0 and with_margin.margin == 0.2  # a copy; the original is untouched
    # a state 0.15 m from a wall: valid for the footprint, not for a 0.2 m margin
    near = problem.start.copy()
    near[:2] = problem.maze.cell_to_world((2, 2)) + np.array([0.0, 0.0])
    near[2] = 0.0
    wall_x = problem.maze.cell_to_world((2, 3))[0] + 0.5  # the east wall's face at column 4
    near[0] = wall_x - 0.175 - 0.15  # front disc centre 0.075 m ahead, radius 0.1 m
    assert float(problem.clearance(near[None])[0]) == pytest.approx(0.15)
    assert problem.is_valid(near[None])[0] and not with_margin.is_valid(near[None])[0]
    with pytest.raises(ValueError, match="margin"):
        make_planner("rrt-uniform", margin=-1.0)


@pytest.mark.parametrize("name", ["rrt-uniform", "sst", "rrt"])
def test_headroom_keeps_every_planned_actuator_state_inside_its_reduced_range(tiny, name):
    headroom = 0.25  # throttle within +-0.75, steering within +-0.3 rad
    # a uniform action held for a whole edge saturates the steering within 0.2 s: rrt-uniform
    # keeps the edge up to there instead of dropping it (SST keeps no partial edges)
    extra = {"keep_valid_prefix": True} if name == "rrt-uniform" else {}
    solved = 0
    for seed in range(4):
        res = make_planner(name, headroom=headroom, **extra).plan(tiny, 5.0, seed)
        assert res.params["headroom"] == headroom
        if res.success:
            solved += 1
            assert np.abs(res.states[:, 4]).max() <= 0.75 + 1e-12
            assert np.abs(res.states[:, 5]).max() <= 0.3 + 1e-12
            assert tiny.is_valid(res.states).all()
    assert solved >= 3


@pytest.mark.parametrize("name", ["rrt-uniform", "sst", "rrt", "ditree"])
def test_headroom_replans_from_a_start_outside_the_reduced_range(tiny, name):
    """A tracker that used the headroom leaves the car at 0.39 rad of a 0.36 rad reduced range: a
    replan from there still plans (before the box reached out to the start, no edge was valid),
    and goes no further out than the start."""
    start = tiny.start.copy()
    start[4], start[5] = -0.95, 0.39
    moving = PlanningProblem(CAR, tiny.maze, start, tiny.goal, CAR.goal_tolerance)
    solved = 0
    for seed in range(3):
        res = make_planner(name, headroom=0.1).plan(moving, 5.0, seed)
        if res.success:
            solved += 1
            assert res.states[:, 4].min() >= -0.95 - 1e-12 and res.states[:, 4].max() <= 0.9 + 1e-12
            assert res.states[:, 5].min() >= -0.36 - 1e-12 and res.states[:, 5].max() <= 0.39 + 1e-12
    assert solved >= 2


def test_headroom_problem_checks_and_validity():
    problem = _problem(OPEN_5x5, (1, 1), (3, 3))
    assert problem.with_headroom(0.0) is problem and problem.actuator_box() == []
    for bad in (-0.1, float("nan"), 1.0):
        with pytest.raises(ValueError, match="headroom must be in"):
            problem.with_headroom(bad)
    tight = problem.with_headroom(0.1)
    assert problem.headroom == 0.0 and tight.headroom == 0.1  # a copy
    assert [(i, round(lo, 9), round(hi, 9)) for i, lo, hi in tight.actuator_box()] == \
        [(4, -0.9, 0.9), (5, -0.36, 0.36)]
    steered = problem.start.copy()
    steered[5] = 0.39  # full lock is 0.4 rad
    assert problem.is_valid(steered[None])[0] and not tight.is_valid(steered[None])[0]
    # the start itself may lie outside (a replan from a moving car): the box reaches out to it
    moving = PlanningProblem(CAR, problem.maze, steered, problem.goal, CAR.goal_tolerance).with_headroom(0.1)
    assert [(i, round(lo, 9), round(hi, 9)) for i, lo, hi in moving.actuator_box()] == \
        [(4, -0.9, 0.9), (5, -0.36, 0.39)]
    assert moving.is_valid(steered[None])[0]
    steered[5] = 0.395
    assert not moving.is_valid(steered[None])[0]
    # the OMPL planners see the same test through their scalar collision hook
    from planners.ompl_rrt import scalar_hooks
    assert scalar_hooks(tight).collides(steered.tolist())
    assert not scalar_hooks(tight).collides(problem.start.tolist())
    assert scalar_hooks(tight).implementation.endswith("+headroom")

    class NoActuators(type(CAR)):
        actuator_limits = {}

    bare = PlanningProblem(NoActuators(), problem.maze, problem.start, problem.goal, CAR.goal_tolerance)
    with pytest.raises(ValueError, match="declares none"):
        bare.with_headroom(0.1)
    with pytest.raises(ValueError, match="headroom"):
        make_planner("rrt-uniform", headroom=1.0)
