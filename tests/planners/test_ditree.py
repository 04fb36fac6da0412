"""DiTree and DP with the shipped checkpoint: statistical success on a tiny map, validated paths."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from ditree_envs.car.robot import CAR  # noqa: E402
from ditree_envs.maze import Maze  # noqa: E402
from ditree_envs.problem import PlanningProblem  # noqa: E402
from planners import make_planner  # noqa: E402
from planners.learning.checkpoint import CheckpointError  # noqa: E402
from planners.learning.sampler import FlowSampler  # noqa: E402
from planners.samplers import AdaptiveSampler, MixtureSampler, UniformSampler  # noqa: E402

OPEN = [[1] * 7] + [[1, 0, 0, 0, 0, 0, 1] for _ in range(5)] + [[1] * 7]
ELL = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 0, 0, 1],
    [1, 1, 1, 1, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1],
]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    torch.set_num_threads(1)


def _problem(grid, start, heading, goal) -> PlanningProblem:
    maze = Maze.load(grid, name="tiny")
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world(start), heading),
                           maze.cell_to_world(goal), CAR.goal_tolerance, name="tiny")


def _has_mujoco() -> bool:
    import importlib.util

    return importlib.util.find_spec("mujoco") is not None


def _check_path(problem: PlanningProblem, result) -> None:
    replay = problem.propagate(problem.start[None], result.actions[None])[0]
    np.testing.assert_allclose(replay, result.states, atol=1e-9)
    assert problem.is_valid(replay).all()
    assert problem.goal_reached(replay[-1:])[0]
    assert not problem.goal_reached(replay[:-1]).any()


def test_ditree_solves_a_tiny_open_map_with_the_shipped_checkpoint():
    problem = _problem(OPEN, (1, 1), 0.0, (5, 5))
    planner = make_planner("ditree")
    solved = 0
    for seed in range(20):
        r = planner.plan(problem, budget_s=3.0, seed=seed)
        if r.success:
            solved += 1
            _check_path(problem, r)
            assert r.implementation.startswith("ditree RRT + flow policy")
            assert r.params["diffusion_goal_bias"] == 0.85
    assert solved >= 18, f"ditree solved {solved}/20"


def test_ditree_and_dp_solve_an_ell_with_validated_paths():
    problem = _problem(ELL, (1, 1), 0.0, (4, 4))
    for name in ("ditree", "dp"):
        planner = make_planner(name)
        solved = 0
        for seed in range(4):
            r = planner.plan(problem, budget_s=2.0, seed=seed)
            if r.success:
                _check_path(problem, r)
                solved += 1
            else:
                assert len(r.actions) == 0
        assert solved >= 3, f"{name} solved {solved}/4"  # both take about 0.1 s here


def test_ditree_is_reproducible_for_a_seed():
    problem = _problem(OPEN, (1, 1), 0.0, (5, 5))
    a = make_planner("ditree").plan(problem, budget_s=5.0, seed=3)
    b = make_planner("ditree").plan(problem, budget_s=5.0, seed=3)
    c = make_planner("ditree").plan(problem, budget_s=5.0, seed=4)
    assert a.success and b.success and c.success
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.states, b.states)
    assert a.actions.shape != c.actions.shape or not np.array_equal(a.actions, c.actions)  # seeded


def test_uniform_fraction_sends_a_share_of_the_expansions_to_uniform_actions():
    problem = _problem(OPEN, (1, 1), 0.0, (5, 5))
    assert isinstance(make_planner("ditree", proposal="policy")._backbone("car").sampler, FlowSampler)
    assert isinstance(make_planner("ditree")._backbone("car").sampler, AdaptiveSampler)  # the car's default
    assert isinstance(make_planner("ditree")._backbone("ant").sampler, FlowSampler) if _has_mujoco() else True
    calls: dict[float, dict[str, int]] = {}
    for fraction in (0.5, 1.0):
        planner = make_planner("ditree", uniform_fraction=fraction)
        mixture = planner._backbone("car").sampler
        assert isinstance(mixture, MixtureSampler) and mixture.fraction == fraction
        assert isinstance(mixture.first, FlowSampler)
        assert isinstance(mixture.second, UniformSampler) and mixture.second.horizon == 64
        rows = calls[fraction] = {"policy": 0, "uniform": 0}
        for key, sampler in (("policy", mixture.first), ("uniform", mixture.second)):
            # the tree asks the policy for simulated edges (sample_edges), uniform for actions
            method = "sample_edges" if hasattr(sampler, "sample_edges") else "sample"
            inner = getattr(sampler, method)
            def counted(problem, states, *args, _inner=inner, _key=key, _rows=rows, **kw):
                _rows[_key] += len(states)
                return _inner(problem, states, *args, **kw)
            setattr(sampler, method, counted)
        r = planner.plan(problem, budget_s=3.0, seed=0)
        assert r.success and r.params["uniform_fraction"] == fraction
        _check_path(problem, r)
        assert rows["policy"] + rows["uniform"] == r.iterations
    assert calls[1.0]["policy"] == 0 and calls[1.0]["uniform"] > 0
    assert calls[0.5]["policy"] > 0 and calls[0.5]["uniform"] > 0


def test_the_adaptive_proposal_plans_valid_paths_and_counts_its_rows():
    from planners.samplers import AdaptiveSampler

    problem = _problem(ELL, (1, 1), 0.0, (4, 4))
    planner = make_planner("ditree", proposal="adaptive")
    assert isinstance(planner._backbone("car").sampler, AdaptiveSampler)
    solved = 0
    for seed in range(6):
        r = planner.plan(problem, budget_s=3.0, seed=seed)
        assert r.extra["policy_rows"] + r.extra["uniform_rows"] == r.iterations
        assert r.params["proposal"] == "adaptive"
        if r.success:
            _check_path(problem, r)
            solved += 1
    assert solved >= 5, f"adaptive ditree solved {solved}/6"
    with pytest.raises(ValueError, match="proposal must be one of policy, adaptive, got 'bandit'"):
        make_planner("ditree", proposal="bandit")
    with pytest.raises(ValueError, match="leave uniform_fraction at 0"):
        make_planner("ditree", proposal="adaptive", uniform_fraction=0.2)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    problem = _problem(OPEN, (1, 1), 0.0, (5, 5))
    for name in ("ditree", "dp"):  # refused when built, before any trial or plan
        with pytest.raises(ValueError, match="checkpoint '.*nope.pt' is not a file"):
            make_planner(name, checkpoint=str(tmp_path / "nope.pt"))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"junk")
    with pytest.raises(CheckpointError, match="corrupt"):
        make_planner("ditree", checkpoint=str(junk)).plan(problem, 1.0, 0)
