"""Action samplers for the tree backbone (:class:`planners.tree.ActionSampler`).

:class:`UniformSampler` draws actions uniformly from the robot's action box and holds each for
``hold`` env steps. The car's actions are rates (throttle rate, steering rate), so a fresh random
action every step (``hold=1``) makes throttle and steering a random walk that barely leaves zero
within an edge; holding one action for the whole edge drives them to their limits and gives
longer, more varied edges (measured in docs/planners.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ditree_envs.problem import PlanningProblem


@dataclass
class UniformSampler:
    """Piecewise-constant uniform random actions.

    Attributes:
        horizon: edge length in env steps (the longest, when ``min_steps`` is set).
        hold: env steps each random action is held (1 = a new action every step).
        min_steps: if set, each edge's length is drawn uniformly from ``min_steps..horizon``
            (OMPL-style random control durations); otherwise every edge is ``horizon`` long.
    """

    horizon: int = 64
    hold: int = 64
    min_steps: int | None = None

    def __post_init__(self) -> None:
        if self.horizon < 1 or self.hold < 1:
            raise ValueError("horizon and hold must be >= 1")
        if self.min_steps is not None and not 1 <= self.min_steps <= self.horizon:
            raise ValueError("min_steps must be in [1, horizon]")

    def sample(self, problem: PlanningProblem, states: np.ndarray, targets: np.ndarray, *,
               rng: np.random.Generator, context=None):
        K = len(states)
        pieces = -(-self.horizon // self.hold)
        u = rng.uniform(problem.action_low, problem.action_high, (K, pieces, problem.action_dim))
        # float32-exact values: the tree stores them in half the memory, losslessly
        u = np.clip(u.astype(np.float32).astype(np.float64), problem.action_low, problem.action_high)
        actions = np.repeat(u, self.hold, axis=1)[:, :self.horizon]
        if self.min_steps is None:
            return actions
        return actions, rng.integers(self.min_steps, self.horizon + 1, K)


@dataclass
class MixtureSampler:
    """Each row from ``second`` with probability ``fraction``, otherwise from ``first``.

    Both samplers must return edges of the same length. DiTree uses it to send a small share of
    its expansions through uniform random actions, which keeps the tree growing where the policy
    keeps proposing the same blocked edge.
    """

    first: object
    second: object
    fraction: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.fraction <= 1.0:
            raise ValueError(f"mixture fraction must be in [0, 1], got {self.fraction}")

    def sample(self, problem: PlanningProblem, states: np.ndarray, targets: np.ndarray, *,
               rng: np.random.Generator, context=None):
        K = len(states)
        use_second = rng.random(K) < self.fraction
        if not use_second.any():
            return self.first.sample(problem, states, targets, rng=rng, context=context)
        if use_second.all():
            return self.second.sample(problem, states, targets, rng=rng, context=context)
        a = self.first.sample(problem, states[~use_second], targets[~use_second], rng=rng,
                              context=_subset(context, ~use_second))
        b = self.second.sample(problem, states[use_second], targets[use_second], rng=rng,
                               context=_subset(context, use_second))
        out = np.empty((K,) + a.shape[1:])
        out[~use_second] = a
        out[use_second] = b
        return out


def _subset(context, mask: np.ndarray):
    """The sample context restricted to the rows in ``mask`` (None stays None)."""
    if context is None:
        return None
    from dataclasses import replace
    return replace(context, nodes=np.asarray(context.nodes)[mask])
