"""Action samplers: :class:`planners.samplers.MixtureSampler` sends each row to one of two
samplers, a ``fraction`` of them to the second, and puts every answer back in its own row."""

from __future__ import annotations

import numpy as np
import pytest

from ditree_envs.car.robot import CAR
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem
from planners.base import Deadline
from planners.samplers import MixtureSampler
from planners.tree import SampleContext

HORIZON = 4


class _Recorder:
    """A sampler whose actions say who made them (``[..., 0]``) and for which row (``[..., 1]``)."""

    def __init__(self, label: float):
        self.label = label
        self.rows: list[np.ndarray] = []
        self.nodes: list[np.ndarray] = []

    def sample(self, problem, states, targets, *, rng, context=None):
        np.testing.assert_array_equal(targets[:, 0], states[:, 0])  # states and targets stay paired
        self.rows.append(states[:, 0].copy())
        if context is not None:
            self.nodes.append(np.asarray(context.nodes).copy())
        rng.random(len(states))  # a sampler draws from the same generator
        out = np.empty((len(states), HORIZON, 2))
        out[..., 0] = self.label
        out[..., 1] = states[:, :1]
        return out


@pytest.fixture(scope="module")
def problem() -> PlanningProblem:
    maze = Maze.load([[1, 1, 1], [1, 0, 1], [1, 1, 1]], name="cell")
    return PlanningProblem(CAR, maze, CAR.start_state((0.0, 0.0)), np.zeros(2), CAR.goal_tolerance)


def _rows(k: int) -> np.ndarray:
    s = np.zeros((k, CAR.state_dim))
    s[:, 0] = np.arange(k)  # the row id, to follow each row through the mixture
    return s


def test_a_fraction_of_the_rows_goes_to_the_second_sampler(problem):
    K = 4000
    first, second = _Recorder(0.0), _Recorder(1.0)
    states = _rows(K)
    context = SampleContext(tree=None, nodes=np.arange(K) + 100, deadline=Deadline(60.0))
    out = MixtureSampler(first, second, 0.25).sample(problem, states, states.copy(),
                                                     rng=np.random.default_rng(0), context=context)
    assert out.shape == (K, HORIZON, 2)
    from_second = out[:, 0, 0] == 1.0
    assert 0.22 < from_second.mean() < 0.28
    np.testing.assert_array_equal(out[..., 1], np.repeat(states[:, :1], HORIZON, axis=1))  # own row
    assert (out[from_second, :, 0] == 1.0).all() and (out[~from_second, :, 0] == 0.0).all()
    np.testing.assert_array_equal(second.rows[0], np.flatnonzero(from_second))
    np.testing.assert_array_equal(first.rows[0], np.flatnonzero(~from_second))
    np.testing.assert_array_equal(second.nodes[0], np.flatnonzero(from_second) + 100)
    np.testing.assert_array_equal(first.nodes[0], np.flatnonzero(~from_second) + 100)


def test_the_split_is_seeded(problem):
    states = _rows(200)

    def split(seed: int) -> np.ndarray:
        out = MixtureSampler(_Recorder(0.0), _Recorder(1.0), 0.5).sample(
            problem, states, states, rng=np.random.default_rng(seed))
        return out[:, 0, 0]

    np.testing.assert_array_equal(split(3), split(3))
    assert not np.array_equal(split(3), split(4))


@pytest.mark.parametrize("fraction, calls", [(0.0, (1, 0)), (1.0, (0, 1))])
def test_fraction_zero_and_one_use_one_sampler(problem, fraction, calls):
    first, second = _Recorder(0.0), _Recorder(1.0)
    states = _rows(50)
    out = MixtureSampler(first, second, fraction).sample(problem, states, states,
                                                         rng=np.random.default_rng(0))
    assert (len(first.rows), len(second.rows)) == calls
    assert (out[:, :, 0] == fraction).all()


@pytest.mark.parametrize("fraction", [-0.1, 1.5])
def test_a_fraction_outside_zero_one_is_refused(fraction):
    with pytest.raises(ValueError, match="mixture fraction"):
        MixtureSampler(_Recorder(0.0), _Recorder(1.0), fraction)


def test_fraction_zero_draws_nothing_so_the_first_sampler_sees_its_own_draws(problem):
    states = _rows(20)
    rng_alone, rng_mix = np.random.default_rng(5), np.random.default_rng(5)
    alone = _Recorder(0.0).sample(problem, states, states, rng=rng_alone)
    mixed = MixtureSampler(_Recorder(0.0), _Recorder(1.0), 0.0).sample(problem, states, states, rng=rng_mix)
    np.testing.assert_array_equal(alone, mixed)
    assert rng_alone.random() == rng_mix.random()


class _Lengths(_Recorder):
    """A recorder that returns ``(actions, lengths)`` and keeps the feedback it is given."""

    def __init__(self, label: float):
        super().__init__(label)
        self.fed: list[np.ndarray] = []

    def sample(self, problem, states, targets, *, rng, context=None):
        return super().sample(problem, states, targets, rng=rng, context=context), np.full(len(states), 2)

    def feedback(self, kept):
        self.fed.append(np.asarray(kept).copy())


def test_lengths_and_feedback_go_to_each_samplers_own_rows(problem):
    first, second = _Lengths(0.0), _Recorder(1.0)
    states = _rows(40)
    mix = MixtureSampler(first, second, 0.5)
    out, lengths = mix.sample(problem, states, states, rng=np.random.default_rng(1))
    from_first = out[:, 0, 0] == 0.0
    assert 0 < from_first.sum() < 40
    np.testing.assert_array_equal(lengths, np.where(from_first, 2, HORIZON))
    kept = np.arange(40) % 3 == 0
    mix.feedback(kept[:30])  # a goal ended the batch after 30 rows
    np.testing.assert_array_equal(first.fed[0], kept[:30][from_first[:30]])


class _Simulating(_Recorder):
    """A recorder that also simulates its rows (``sample_edges``), as the closed-loop policy does."""

    def sample_edges(self, problem, states, targets, *, rng, context=None):
        from planners.samplers import Edges

        actions = self.sample(problem, states, targets, rng=rng, context=context)
        return Edges(actions, states=problem.propagate(states, actions) + 1000.0)  # marked


def test_a_mixture_hands_over_the_states_of_every_row_or_of_none(problem):
    from planners.samplers import draw_edges

    states = _rows(30)
    states[:, 3] = 1.0  # moving: the propagated states differ from the inputs
    mix = MixtureSampler(_Simulating(0.0), _Recorder(1.0), 0.5)
    edges = draw_edges(mix, problem, states, states, rng=np.random.default_rng(2))
    first = edges.actions[:, 0, 0] == 0.0
    assert 0 < first.sum() < 30 and edges.states.shape == (30, HORIZON + 1, CAR.state_dim)
    truth = problem.propagate(states, edges.actions)
    np.testing.assert_array_equal(edges.states[first], truth[first] + 1000.0)  # the sampler's own
    np.testing.assert_array_equal(edges.states[~first], truth[~first])          # propagated here
    # sample() keeps its form, and the same draws give the same actions
    np.testing.assert_array_equal(mix.sample(problem, states, states, rng=np.random.default_rng(2)),
                                  edges.actions)
    plain = draw_edges(MixtureSampler(_Recorder(0.0), _Recorder(1.0), 0.5), problem, states, states,
                       rng=np.random.default_rng(2))
    assert plain.states is None and plain.lengths is None


# --- the adaptive proposal ------------------------------------------------------------------------
def _two_regions(k: int) -> np.ndarray:
    """``k`` rows at x = 0.5 (region 0) and ``k`` at x = 4.5 (region 2 with 2 m regions)."""
    s = np.zeros((2 * k, CAR.state_dim))
    s[k:, 0] = 4.5
    s[:k, 0] = 0.5
    return s


def _run_bandit(problem, sampler, rounds: int, kept_by) -> np.ndarray:
    """Drive ``sampler`` for ``rounds`` batches; ``kept_by(arm_label, x)`` says whether the tree
    kept a row. Returns the share of uniform rows per region over the last quarter of the rounds."""
    rng = np.random.default_rng(1)
    late = np.zeros((2, 2))
    for r in range(rounds):
        states = _two_regions(8)
        out = sampler.sample(problem, states, states.copy(), rng=rng)
        label = out[:, 0, 0]
        sampler.feedback(np.array([kept_by(lab, x) for lab, x in zip(label, states[:, 0])]))
        if r >= 3 * rounds // 4:
            for region, x in enumerate((0.5, 4.5)):
                rows = states[:, 0] == x
                late[region] += ((label[rows] == 1.0).sum(), rows.sum())
    return late[:, 0] / late[:, 1]


def test_the_adaptive_proposal_learns_per_region_which_arm_expands(problem):
    from planners.samplers import AdaptiveSampler

    sampler = AdaptiveSampler(_Recorder(0.0), _Recorder(1.0), region_m=2.0, prior=2.0, policy_bonus=0.1)
    # region 0 (x = 0.5) is a corridor: only the policy's edges survive; region 2 (x = 4.5) is an
    # open floor where the policy's edges keep hitting a box and uniform edges are kept
    share = _run_bandit(problem, sampler, 200, lambda arm, x: (arm == 0.0) == (x < 2.0))
    assert share[0] < 0.1, share   # the corridor keeps the policy
    assert share[1] > 0.8, share   # the open floor goes uniform
    assert sampler.arm_counts.sum() == 200 * 16


def test_the_adaptive_proposal_keeps_the_policy_where_both_arms_are_kept(problem):
    from planners.samplers import AdaptiveSampler

    sampler = AdaptiveSampler(_Recorder(0.0), _Recorder(1.0), region_m=2.0, policy_bonus=0.15)
    share = _run_bandit(problem, sampler, 100, lambda arm, x: True)
    assert (share < 0.05).all(), share  # equal rates: the bonus keeps the policy's path quality


def test_the_adaptive_proposal_forgets_at_reset(problem):
    from planners.samplers import AdaptiveSampler

    sampler = AdaptiveSampler(_Recorder(0.0), _Recorder(1.0), region_m=2.0, prior=2.0, policy_bonus=0.1)
    _run_bandit(problem, sampler, 100, lambda arm, x: arm == 1.0)
    sampler.reset()
    assert sampler.arm_counts.sum() == 0 and not sampler._regions
    with pytest.raises(ValueError, match="region_m"):
        AdaptiveSampler(_Recorder(0.0), _Recorder(1.0), region_m=0.0)


def test_uniform_ramps_start_from_the_nodes_last_action(problem):
    from planners.samplers import UniformSampler
    from planners.tree import Tree

    tree = Tree(problem.start, 2)
    last = np.array([9.0, -1.5])
    node = tree.add(problem.start, 0, np.array([[0.0, 0.0], last]), None, 1.0)
    context = SampleContext(tree=tree, nodes=np.array([node, 0]), deadline=Deadline(60.0))
    ramped = UniformSampler(64, hold=16, ramp=8).sample(problem, _rows(2), _rows(2),
                                                        rng=np.random.default_rng(5), context=context)
    jumps = UniformSampler(64, hold=16).sample(problem, _rows(2), _rows(2), rng=np.random.default_rng(5))
    # the same random values are reached and held after the ramp
    np.testing.assert_allclose(ramped[:, 8:16], jumps[:, 8:16], atol=1e-5)
    # the first step moves an eighth of the way from the node's last action (zeros at the root)
    np.testing.assert_allclose(ramped[0, 0], last + (jumps[0, 0] - last) / 8, atol=1e-5)
    np.testing.assert_allclose(ramped[1, 0], jumps[1, 0] / 8, atol=1e-5)
    step = np.abs(np.diff(ramped, axis=1)).max(axis=(0, 1))
    span = problem.action_high - problem.action_low
    assert (step <= span / 8 + 1e-6).all()  # never more than an eighth of the range per step
    assert (np.abs(np.diff(jumps, axis=1)).max(axis=(0, 1)) > span / 4).all()
    with pytest.raises(ValueError, match="ramp must be in"):
        UniformSampler(64, hold=8, ramp=9)
