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
class Edges:
    """One batch of proposed edges, as :func:`draw_edges` and ``sample_edges`` return it.

    Attributes:
        actions: ``[K, T, m]``.
        lengths: ``[K]``, the steps of each row to use, or None for all ``T``.
        states: ``[K, T+1, n]``, exactly ``problem.propagate(starts, actions)``, when the sampler
            simulated the edges while it sampled them (the closed-loop policy does), or None: the
            tree then propagates them itself.
    """

    actions: np.ndarray
    lengths: np.ndarray | None = None
    states: np.ndarray | None = None

    def as_sample(self):
        """The :meth:`ActionSampler.sample` form: ``actions`` or ``(actions, lengths)``."""
        return self.actions if self.lengths is None else (self.actions, self.lengths)

    def trajectories(self, problem: PlanningProblem, starts: np.ndarray) -> np.ndarray:
        """``[K, T+1, n]``: the sampler's :attr:`states`, or the edges propagated from ``starts``
        where it simulated none."""
        return self.states if self.states is not None else problem.propagate(starts, self.actions)


def _plain_edges(sampler, problem: PlanningProblem, states: np.ndarray, targets: np.ndarray, *,
                 rng: np.random.Generator, **kw) -> Edges:
    out = sampler.sample(problem, states, targets, rng=rng, **kw)
    actions, lengths = out if isinstance(out, tuple) else (out, None)
    return Edges(np.asarray(actions, dtype=np.float64),
                 None if lengths is None else np.asarray(lengths, dtype=np.intp))


def draw_edges(sampler, problem: PlanningProblem, states: np.ndarray, targets: np.ndarray, *,
               rng: np.random.Generator, **kw) -> Edges:
    """``sampler``'s edges for these rows: its ``sample_edges`` where it has one (a sampler that
    simulates while it samples hands over the trajectories, so the tree does not simulate the
    same steps twice), else its ``sample``; ``kw`` (``context``, ``prev_actions``) goes to
    either. Trajectories of the wrong shape are an error."""
    fn = getattr(sampler, "sample_edges", None)
    if fn is None:
        return _plain_edges(sampler, problem, states, targets, rng=rng, **kw)
    out = fn(problem, states, targets, rng=rng, **kw)
    K, T = out.actions.shape[:2]
    if out.states is not None and out.states.shape != (K, T + 1, problem.state_dim):
        raise ValueError(f"{type(sampler).__name__}.sample_edges returned states of shape "
                         f"{out.states.shape} for actions {out.actions.shape}; expected "
                         f"{(K, T + 1, problem.state_dim)}")
    return out


@dataclass
class UniformSampler:
    """Piecewise-constant uniform random actions.

    Attributes:
        horizon: edge length in env steps (the longest, when ``min_steps`` is set).
        hold: env steps each random action is held (1 = a new action every step).
        min_steps: if set, each edge's length is drawn uniformly from ``min_steps..horizon``
            (OMPL-style random control durations); otherwise every edge is ``horizon`` long.
        ramp: if > 0, each piece moves linearly from the action before it (for the first piece:
            the last action of the expanded node's incoming edge, read from the tree in the
            sample context) to its random value over ``ramp`` steps, instead of jumping. The
            same reachable actions, without a step change at every piece: paths mixing these
            edges with a policy's stay smooth (``smoothness`` is the mean squared action change).
    """

    horizon: int = 64
    hold: int = 64
    min_steps: int | None = None
    ramp: int = 0

    def __post_init__(self) -> None:
        if self.horizon < 1 or self.hold < 1:
            raise ValueError("horizon and hold must be >= 1")
        if self.min_steps is not None and not 1 <= self.min_steps <= self.horizon:
            raise ValueError("min_steps must be in [1, horizon]")
        if not 0 <= self.ramp <= self.hold:
            raise ValueError(f"ramp must be in [0, hold={self.hold}], got {self.ramp}")

    def sample(self, problem: PlanningProblem, states: np.ndarray, targets: np.ndarray, *,
               rng: np.random.Generator, context=None):
        K = len(states)
        pieces = -(-self.horizon // self.hold)
        u = rng.uniform(problem.action_low, problem.action_high, (K, pieces, problem.action_dim))
        # float32-exact values: the tree stores them in half the memory, losslessly
        u = np.clip(u.astype(np.float32).astype(np.float64), problem.action_low, problem.action_high)
        actions = np.repeat(u, self.hold, axis=1)[:, :self.horizon]
        if self.ramp > 0:
            prev = np.zeros((K, problem.action_dim))
            if context is not None and getattr(context, "tree", None) is not None:
                prev = context.tree.incoming_actions(context.nodes)
            before = np.repeat(np.concatenate([prev[:, None], u[:, :-1]], axis=1), self.hold,
                               axis=1)[:, :self.horizon]
            w = np.minimum(1.0, (np.arange(self.horizon) % self.hold + 1) / self.ramp)[None, :, None]
            actions = (before + w * (actions - before)).astype(np.float32).astype(np.float64)
            actions = np.clip(actions, problem.action_low, problem.action_high)
        if self.min_steps is None:
            return actions
        return actions, rng.integers(self.min_steps, self.horizon + 1, K)


class _RowSplit:
    """A sampler that sends each row to one of two samplers (``_split`` chooses and calls them)."""

    def sample(self, problem: PlanningProblem, states: np.ndarray, targets: np.ndarray, *,
               rng: np.random.Generator, context=None):
        return self._split(problem, states, targets, rng, context, simulate=False).as_sample()

    def sample_edges(self, problem: PlanningProblem, states: np.ndarray, targets: np.ndarray, *,
                     rng: np.random.Generator, context=None) -> Edges:
        """As :meth:`sample`, as :class:`Edges` with the trajectories the chosen samplers
        simulated (see :func:`split_rows`)."""
        return self._split(problem, states, targets, rng, context, simulate=True)

    def _split(self, problem, states, targets, rng, context, simulate: bool) -> Edges:
        raise NotImplementedError


@dataclass
class MixtureSampler(_RowSplit):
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

    def _split(self, problem, states, targets, rng, context, simulate: bool) -> Edges:
        if self.fraction > 0:
            use_second = rng.random(len(states)) < self.fraction
        else:  # no draw: with fraction 0 the first sampler sees exactly the draws it would alone
            use_second = np.zeros(len(states), dtype=bool)
        self._pending = use_second
        return split_rows(self.first, self.second, use_second, problem, states, targets, rng, context,
                          simulate)

    def feedback(self, kept: np.ndarray) -> None:
        """Pass each sampler the outcomes of its own rows of the last :meth:`sample`."""
        use_second = getattr(self, "_pending", None)
        if use_second is None:
            return
        self._pending = None
        kept = np.asarray(kept, dtype=bool)
        mask = use_second[:len(kept)]
        for sampler, rows in ((self.first, ~mask), (self.second, mask)):
            if hasattr(sampler, "feedback"):
                sampler.feedback(kept[rows])

    def reset(self) -> None:
        self._pending = None
        for sampler in (self.first, self.second):
            if hasattr(sampler, "reset"):
                sampler.reset()


def split_rows(first, second, use_second: np.ndarray, problem: PlanningProblem, states: np.ndarray,
               targets: np.ndarray, rng: np.random.Generator, context=None,
               simulate: bool = False) -> Edges:
    """Rows where ``use_second`` is True from ``second``, the others from ``first`` (each sampler
    sees only its rows and their context), put back in their own rows. Where either gives
    lengths the result has them (a sampler without lengths uses whole edges); both must return
    edges of the same length. With ``simulate``, each sampler is asked for its trajectories
    (:func:`draw_edges`), and where only one of them simulated its rows the other's are
    propagated here, so that the result has the trajectories of every row or of none."""
    draw = draw_edges if simulate else _plain_edges
    if not use_second.any():
        return draw(first, problem, states, targets, rng=rng, context=context)
    if use_second.all():
        return draw(second, problem, states, targets, rng=rng, context=context)
    parts = [(~use_second, draw(first, problem, states[~use_second], targets[~use_second], rng=rng,
                                context=_subset(context, ~use_second))),
             (use_second, draw(second, problem, states[use_second], targets[use_second], rng=rng,
                               context=_subset(context, use_second)))]
    (_, a), (_, b) = parts
    if a.actions.shape[1:] != b.actions.shape[1:]:
        raise ValueError(f"mixed samplers must return edges of one shape, got {a.actions.shape[1:]} "
                         f"and {b.actions.shape[1:]}")
    out = Edges(np.empty((len(states),) + a.actions.shape[1:]))
    if a.lengths is not None or b.lengths is not None:
        out.lengths = np.empty(len(states), dtype=np.intp)
    if a.states is not None or b.states is not None:
        out.states = np.empty((len(states), out.actions.shape[1] + 1, problem.state_dim))
    for rows, e in parts:
        out.actions[rows] = e.actions
        if out.lengths is not None:
            out.lengths[rows] = e.actions.shape[1] if e.lengths is None else e.lengths
        if out.states is not None:
            out.states[rows] = e.trajectories(problem, states[rows])
    return out


def _subset(context, mask: np.ndarray):
    """The sample context restricted to the rows in ``mask`` (None stays None)."""
    if context is None:
        return None
    from dataclasses import replace
    return replace(context, nodes=np.asarray(context.nodes)[mask])


@dataclass
class AdaptiveSampler(_RowSplit):
    """A two-armed bandit per region between a learned ``policy`` sampler and ``uniform`` actions.

    Each row's arm is chosen by Thompson sampling on how often that arm's expansions from the
    same region were kept by the tree (not dropped on a collision). A region is a square of
    ``region_m`` metres around the expanded node's position; its counts are pulled towards the
    arm's rate over the whole tree by ``prior`` pseudo-counts, so a new region starts from what
    the arm has done elsewhere. The policy is preferred by ``policy_bonus``: a uniform row is
    only chosen where uniform edges are kept clearly more often, because uniform edges make
    longer, wigglier paths (docs/speed.md). In corridors, where uniform edges hit walls, the
    policy keeps nearly every row; where the policy keeps proposing a blocked edge (open floors
    with boxes, unlike its training corridors), uniform expansions take over locally.

    The tree reports each row's outcome through :meth:`feedback` (see
    :class:`planners.tree.ActionSampler`). Both samplers must return edges of the same length.
    ``arm_counts`` records the rows per arm for the result's ``extra``.
    """

    policy: object
    uniform: object
    region_m: float = 2.0
    prior: float = 4.0
    policy_bonus: float = 0.15

    def __post_init__(self) -> None:
        if self.region_m <= 0 or self.prior < 0:
            raise ValueError(f"region_m must be > 0 and prior >= 0, got {self.region_m}, {self.prior}")
        self.reset()

    def reset(self) -> None:
        """Forget every count (the tree calls it at the start of each search)."""
        self._regions: dict[tuple, np.ndarray] = {}  # region -> [arm, (kept, tried)]
        self._global = np.ones((2, 2))  # the same over the whole tree, from a Beta(1, 1) per arm
        self._pending: tuple[np.ndarray, list] | None = None
        self.arm_counts = np.zeros(2, dtype=np.int64)

    def _split(self, problem, states, targets, rng, context, simulate: bool) -> Edges:
        K = len(states)
        cells = np.floor(problem.robot.position(states) / self.region_m).astype(np.int64)
        keys = [tuple(c) for c in cells]
        g = self._global[:, 0] / self._global[:, 1]
        empty = np.zeros((2, 2))
        counts = np.array([self._regions.get(k, empty) for k in keys]).reshape(K, 2, 2)
        kept, tried = counts[..., 0], counts[..., 1]
        a = 1.0 + kept + self.prior * g[None, :]
        b = 1.0 + (tried - kept) + self.prior * (1.0 - g[None, :])
        draw = rng.beta(a, b)
        use_uniform = draw[:, 1] > draw[:, 0] + self.policy_bonus
        self._pending = (use_uniform, keys)
        self.arm_counts += [int((~use_uniform).sum()), int(use_uniform.sum())]
        return split_rows(self.policy, self.uniform, use_uniform, problem, states, targets, rng, context,
                          simulate)

    def feedback(self, kept: np.ndarray) -> None:
        """The outcome of the rows of the last :meth:`sample`: ``kept`` True where the edge (or
        its kept prefix) entered the tree or reached the goal, for the first ``len(kept)`` rows
        (the rest were never looked at and are not counted)."""
        if self._pending is None:
            return
        use_uniform, keys = self._pending
        self._pending = None
        for arm, key, ok in zip(use_uniform.astype(int), keys, np.asarray(kept, dtype=bool)):
            self._regions.setdefault(key, np.zeros((2, 2)))[arm] += (ok, 1)
            self._global[arm] += (ok, 1)
