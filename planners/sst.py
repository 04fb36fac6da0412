"""sst: Stable Sparse RRT (Li, Littlefield and Bekris, IJRR 2016).

OMPL's ``control.SST`` is used where the installed OMPL can construct it (OMPL 2.0.1's Python
bindings define no constructor for it, so on that version this module's own SST runs) and the
run stops at its first solution with the length cost (an anytime run, which records its cost
history, or a duration cost always runs this module's SST); each result's ``implementation``
says which one ran.

The project's own SST is the RRT backbone of :mod:`planners.tree` with SST's two rules:

* **selection (BestNear)**: among the active nodes within ``selection_radius`` (δ_BN) of the
  random target, expand the one with the lowest path cost; when there is none, the nearest
  active node;
* **pruning with witnesses**: a new node is kept only if it is the cheapest node near its
  witness. The witness is the nearest witness point within ``pruning_radius`` (δ_s) of the new
  node, or the new node's own state when there is none. A kept node replaces the witness's
  previous representative, which becomes inactive (never selected again) and is deleted with any
  chain of inactive ancestors that are left without children.

* **best-cost pruning** (once a solution exists): a new node whose cost plus a lower bound of its
  cost to the goal is not below the best solution's cost is not added. With ``informed`` the
  bound takes the maze's shortest route into account (:meth:`GeodesicGuide.lower_bound`), and
  each time the best cost drops the active nodes that can no longer pay are retired.

Expansion is Monte-Carlo propagation, as in the paper: one uniformly random action held for a
random duration of ``min_steps..max_steps`` env steps. Every step of the edge is collision- and
goal-checked (the backbone's rule); SST keeps no partial edges. The cost (``cost``) is the path's
planar length (the default) or its duration. By default the search stops at the first solution
(the comparison point of the benchmark); ``anytime=True`` keeps improving it until the budget ends
and records each improvement in ``PlanResult.cost_history``.

:class:`SSTBackbone` takes any action sampler: :mod:`planners.ditree_sst` runs it with DiTree's.
With ``optimise_share`` > 0 an anytime run also spends that share of its time after the first
solution on the local optimiser of :mod:`planners.local_opt` (windows of the best path's own
actions driven in fewer steps); 0, the default, is SST as published.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ditree_envs.problem import PlanningProblem

from .base import COST_METRICS, Deadline, PlanResult, param, resolve_robot_defaults
from .checks import Ranges
from .guide import GeodesicGuide, footprint_radius
from .local_opt import shorten_window
from .nn import NearestNeighbors
from .ompl_rrt import check_durations
from .samplers import UniformSampler
from .tree import ActionSampler, BackboneConfig, RRTBackbone, Tree


@dataclass
class SSTConfig(BackboneConfig):
    """Backbone tunables plus SST's radii, durations and stopping rule."""

    selection_radius: float | None = param(None, "δ_BN [metric units, m for the planar metric]: "
                                                 "the best-cost node within this radius of the "
                                                 "target is expanded (0 = plain nearest, i.e. "
                                                 "RRT); None: the robot's default (car 0.2, ant 0.8)")
    pruning_radius: float | None = param(None, "δ_s: one witness (and one active node) per ball of "
                                               "this radius; larger = sparser tree; None: the "
                                               "robot's default (car 0.1, ant 0.4)")
    min_steps: int = param(0, "shortest Monte-Carlo edge in env steps; 0: the robot's default "
                              "(car 8, ant 2)")
    max_steps: int = param(0, "longest Monte-Carlo edge in env steps; 0: the robot's default "
                              "(car 64, ant 20)")
    anytime: bool = param(False, "keep improving the first solution until the budget ends "
                                 "(False: stop at the first solution)")
    cost: str = param("length_m", "what SST minimises: 'length_m' (planar path length) or "
                                  "'duration_s' (path duration, time-optimal)")
    informed: bool = param(False, "best-cost pruning with the maze's shortest route (a grid "
                                  "lower bound, planners.guide) instead of the straight line to "
                                  "the goal, and each time the best cost drops the active nodes "
                                  "that can no longer lead to a cheaper solution are retired "
                                  "(the project's SST only)")
    optimise_share: float = param(0.0, "share of the time after the first solution spent "
                                       "optimising windows of the best path's own actions "
                                       "(planners/local_opt.py: a window driven in 2-8 % fewer "
                                       "steps to the same state, or into the goal, by "
                                       "Levenberg-Marquardt on the robot's dynamics and "
                                       "clearance; the project's SST only; 0: none, SST as "
                                       "published)")
    optimise_window: int = param(64, "the longest window of env steps one optimisation replaces")
    optimise_iters: int = param(25, "Levenberg-Marquardt iterations per optimisation")
    implementation: str = param("auto", "'auto': OMPL's control.SST when the installed OMPL can "
                                        "construct it, else the project's; 'ditree': always the "
                                        "project's")

    RANGES: ClassVar[Ranges] = {**BackboneConfig.RANGES, "selection_radius": (0.0, None),
                                "pruning_radius": (0.0, None), "min_steps": (0, None),
                                "max_steps": (0, None), "optimise_share": (0.0, 1.0),
                                "optimise_window": (2, None), "optimise_iters": (1, None)}

    def __post_init__(self) -> None:
        super().__post_init__()
        check_cost(self)


def check_cost(cfg) -> None:
    if cfg.cost not in COST_METRICS:
        raise ValueError(f"cost must be one of {', '.join(COST_METRICS)}, got {cfg.cost!r}")


class TimeShare:
    """The share of the improving phase's time one pass may take, kept as a ledger: the time it
    may have spent grows by ``share`` times the time that passes, and it runs while what it has
    spent is within that. With ``patience`` > 0 the share halves (to no less than ``floor`` times
    its start) after that many runs in a row that kept nothing, and returns to its start at
    :meth:`restore`: shortcuts pay after a new path and stop paying once it is locally tight,
    when the tree should have the time."""

    def __init__(self, share: float, patience: int = 0, floor: float = 1 / 16):
        self.start_share, self.share = float(share), float(share)
        self.patience, self.min_share = int(patience), float(share) * floor
        self.allowed = self.spent = 0.0
        self.misses = self.halvings = 0
        self._last: float | None = None

    def may_run(self, now: float) -> bool:
        """Whether the pass may run at elapsed time ``now`` (the first call starts the clock)."""
        if self._last is not None:
            self.allowed += self.share * (now - self._last)
        self._last = now
        return self.spent <= self.allowed

    def ran(self, seconds: float, kept: bool) -> None:
        """Book one run: its time, and whether it kept a path."""
        self.spent += seconds
        if kept:
            self.restore()
            return
        self.misses += 1
        if self.patience and self.misses >= self.patience and self.share > self.min_share:
            self.share, self.misses = max(self.share / 2, self.min_share), 0
            self.halvings += 1

    def restore(self) -> None:
        self.share, self.misses = self.start_share, 0


class SSTBackbone(RRTBackbone):
    """The RRT backbone with SST's BestNear selection, witness pruning and best-cost pruning.

    ``cfg`` needs ``selection_radius``, ``pruning_radius``, ``anytime``, ``cost`` and the
    ``optimise_*`` tunables (an :class:`SSTConfig`, or another planner's config with those
    fields); ``sampler`` defaults to SST's Monte-Carlo propagation (``min_steps..max_steps``).

    After the first solution, :meth:`improve` spends ``optimise_share`` of the time on the local
    optimiser of :mod:`planners.local_opt`; a subclass's improving pass can call the same
    :meth:`_optimise` and keep paths through :meth:`_accept`.
    """

    def __init__(self, cfg, sampler: ActionSampler | None = None,
                 implementation: str = "ditree SST (numpy)"):
        if sampler is None:
            sampler = UniformSampler(cfg.max_steps, cfg.max_steps, cfg.min_steps)
        super().__init__(sampler, cfg, implementation=implementation)
        self.cost_metric = cfg.cost

    def edge_cost(self, steps: np.ndarray, length: np.ndarray) -> np.ndarray:
        if self.cost_metric == "duration_s":
            return np.broadcast_to(steps * self.problem.dt, np.shape(length))
        return length

    def cost_to_go(self, state: np.ndarray) -> float:
        """A lower bound of the cost from ``state`` to the goal region: the straight-line gap to
        it, or with ``informed`` the longer of that and the maze's route (over the robot's
        ``max_speed`` for a duration cost; 0 for a robot without one). :meth:`costs_to_go` for
        one state, without numpy's per-call overhead: :meth:`insert` asks node by node."""
        problem = self.problem
        gap = float(problem.goal_distance(state[None])[0])
        if self.route is not None:
            x, y = problem.robot.position(state)
            gap = max(gap, self.route.lower_bound_at(float(x), float(y)))
        gap = max(0.0, gap - problem.goal_tolerance)
        if self.cost_metric == "duration_s":
            vmax = getattr(problem.robot, "max_speed", None)
            return gap / vmax if vmax else 0.0
        return gap

    def costs_to_go(self, states: np.ndarray) -> np.ndarray:
        """:meth:`cost_to_go` of each of ``states[K, n]``; with ``informed``, the longer of the
        straight line and the maze's route (:meth:`GeodesicGuide.lower_bound`)."""
        problem = self.problem
        gap = problem.goal_distance(states)
        if self.route is not None:
            gap = np.maximum(gap, self.route.lower_bound(problem.robot.position(states)))
        gap = np.maximum(gap - problem.goal_tolerance, 0.0)
        if self.cost_metric == "duration_s":
            vmax = getattr(problem.robot, "max_speed", None)
            return gap / vmax if vmax else np.zeros_like(gap)
        return gap

    def solution_improved(self) -> None:
        """With ``informed``: retire every active node (but the root) whose cost plus its
        :meth:`cost_to_go` is not below the new best cost; it can lead to no cheaper solution,
        and an expansion from it would only be pruned."""
        if self.route is None:
            return
        tree = self.tree
        ids = np.flatnonzero(self.nn.alive_mask()[:tree.count])
        ids = ids[ids > 0]
        if not len(ids):
            return
        dead = ids[tree.cost[ids] + self.costs_to_go(tree.states[ids]) >= self.best_cost]
        for node in dead:
            self._deactivate(int(node))
        self.informed_retired += len(dead)

    def run_stats(self) -> dict:
        out = {"informed_retired": self.informed_retired} if self.route is not None else {}
        if self.cfg.optimise_share:
            out.update(optimise_batches=self.shortcut_stats["optimise_batches"],
                       optimises_kept=self.shortcut_stats["optimises_kept"])
        return out

    # --- improving the best path outside the tree (after the first solution) -----------------
    def path_cost(self, states: np.ndarray, actions: np.ndarray) -> float:
        """The cost of a path or of a stretch of one (``states[T+1]``, ``actions[T]``), by the
        tree's own :meth:`edge_cost`."""
        return float(self.edge_cost(np.asarray(len(actions)), self.problem.path_length(states)))

    def _path_states(self, actions: np.ndarray) -> np.ndarray:
        if self._path_of is not actions:
            self._path = self.problem.propagate(self.problem.start[None], actions[None])[0]
            self._path_of = actions
        return self._path

    def improve(self, actions: np.ndarray, cost: float, rng: np.random.Generator,
                deadline: Deadline):
        """SST's own pass: the local optimiser, ``optimise_share`` of the time."""
        ledger = self.optimise_ledger
        if ledger is None or len(actions) < 2 or not ledger.may_run(deadline.elapsed()):
            return None
        t0, better = time.perf_counter(), None
        try:
            better = self._optimise(actions, cost, rng, deadline)
            return better
        finally:
            ledger.ran(time.perf_counter() - t0, better is not None)

    def _optimise(self, actions: np.ndarray, cost: float, rng: np.random.Generator,
                  deadline: Deadline):
        """One local optimisation of a window of the best path (:func:`shorten_window`), kept
        after :meth:`_accept`, or None."""
        cfg = self.cfg
        self.shortcut_stats["optimise_batches"] += 1
        new = shorten_window(self.problem, actions, self._path_states(actions), rng,
                             cfg.optimise_window, cfg.optimise_iters, deadline=deadline)
        return None if new is None else self._accept(new, cost, "optimises_kept")

    def _accept(self, new: np.ndarray, cost: float, counter: str):
        """``new`` actions re-simulated from the start, cut at their first goal state: ``(actions,
        cost)`` when that path is valid and cheaper than ``cost``, else None."""
        problem = self.problem
        states = problem.propagate(problem.start[None], new[None])[0]
        hit = np.flatnonzero(problem.goal_reached(states[1:]))
        if not len(hit):
            return None
        new, states = new[:hit[0] + 1], states[:hit[0] + 2]
        if not problem.is_valid(states).all():
            return None
        c = self.path_cost(states, new)
        if c >= cost:
            return None
        self.shortcut_stats[counter] += 1
        self._path, self._path_of = states, new
        return new, c

    def reset(self, problem: PlanningProblem, tree: Tree) -> None:
        super().reset(problem, tree)
        self.route = None   # the map heuristic whose lower bound prunes, with ``informed``
        self.informed_retired = 0
        if getattr(self.cfg, "informed", False):
            self.route = self.guide if self.guide is not None else GeodesicGuide(
                problem.maze, problem.goal, footprint_radius(problem.robot))
        self._path_of: np.ndarray | None = None   # the actions whose states self._path holds
        self.shortcut_stats = {"optimise_batches": 0, "optimises_kept": 0}
        share = float(self.cfg.optimise_share or 0.0)
        self.optimise_ledger = TimeShare(share) if share > 0 else None
        self.witnesses = NearestNeighbors(self.nn.dim)
        self.rep: list[int] = []          # witness -> its representative node (or -1)
        root = self.features(tree.states[:1])
        self.witnesses.add(root)
        self.rep.append(0)

    def select(self, target_features: np.ndarray) -> np.ndarray:
        r = self.cfg.selection_radius
        if r <= 0:
            return self.nn.nearest(target_features)[0]
        cost = self.tree.cost
        ids = np.full(len(target_features), -1, dtype=np.intp)
        for k, near in enumerate(self.nn.within_many(target_features, r)):
            if len(near):
                ids[k] = near[np.argmin(cost[near])]
        empty = ids < 0
        if empty.any():
            ids[empty] = self.nn.nearest(target_features[empty])[0]
        return ids

    def insert(self, parent: int, actions: np.ndarray, edge_states: np.ndarray, edge_cost: float,
               goal: bool) -> int:
        tree = self.tree
        if not self.nn.alive(parent):
            return -1  # deactivated earlier in this batch
        end = edge_states[-1]
        cost = tree.cost[parent] + edge_cost
        if cost + self.cost_to_go(end) >= self.best_cost:
            return -1  # cannot lead to a cheaper solution
        f = self.features(end[None])
        w, d = self.witnesses.nearest(f)
        if d[0] > self.cfg.pruning_radius:
            w = int(self.witnesses.add(f)[0])
            self.rep.append(-1)
        else:
            w = int(w[0])
        old = self.rep[w]
        if old >= 0 and cost >= tree.cost[old]:
            return -1
        i = tree.add(end, parent, actions, edge_states, cost)
        self.nn.add(f)
        self.rep[w] = i
        if old >= 0:
            self._deactivate(old)
        return i

    def _deactivate(self, node: int) -> None:
        """Make a dominated node inactive and delete it and its inactive ancestors once leaves."""
        tree = self.tree
        if not tree.alive[node]:
            return  # retired (max_failures) and deleted with an inactive chain already
        if self.nn.alive(node):
            self.nn.remove(node)   # inactive: never selected again
        while node > 0 and tree.alive[node] and tree.children[node] == 0 and not self.nn.alive(node):
            parent = int(tree.parent[node])
            tree.remove(node)
            node = parent

    def stop_on_goal(self) -> bool:
        return not self.cfg.anytime


def ompl_sst_available() -> bool:
    """Whether the installed OMPL's Python bindings can construct ``control.SST``."""
    try:
        from ompl import base as ob
        from ompl import control as oc
    except ImportError:
        return False
    space = ob.RealVectorStateSpace(1)
    space.setBounds(0.0, 1.0)
    cspace = oc.RealVectorControlSpace(space, 1)
    b = ob.RealVectorBounds(1)
    b.setLow(-1.0)
    b.setHigh(1.0)
    cspace.setBounds(b)
    si = oc.SpaceInformation(space, cspace)
    try:
        oc.SST(si)
    except TypeError:
        return False
    return True


class SST:
    """Stable Sparse RRT: OMPL's where constructible, else the project's (see the module doc)."""

    name = "sst"

    def __init__(self, **params):
        self.cfg = SSTConfig(**params)
        if self.cfg.implementation not in ("auto", "ditree"):
            raise ValueError(f"implementation must be 'auto' or 'ditree', got {self.cfg.implementation!r}")
        check_durations(self.cfg)
        if self.cfg.keep_valid_prefix:
            raise ValueError("SST keeps no partial edges; keep_valid_prefix must be False")

    def plan(self, problem: PlanningProblem, budget_s: float, seed: int) -> PlanResult:
        cfg = resolve_robot_defaults(self.cfg, "sst", problem.robot.name)
        check_durations(cfg, resolved=True)
        if cfg.selection_radius is None or cfg.pruning_radius is None:
            raise ValueError(f"no default SST radii for robot {problem.robot.name!r}; set "
                             "selection_radius and pruning_radius")
        # OMPL's SST records no history and minimises length: ours runs anytime or for a duration
        ompl = (cfg.implementation == "auto" and not cfg.anytime and cfg.cost == "length_m"
                and not cfg.informed and not cfg.optimise_share)
        if ompl and ompl_sst_available():
            return self._plan_ompl(problem, budget_s, seed, cfg)
        return SSTBackbone(cfg).run(problem, budget_s, seed)

    def _plan_ompl(self, problem: PlanningProblem, budget_s: float, seed: int, cfg: SSTConfig) -> PlanResult:
        """OMPL's SST with the OMPL RRT baseline's state space, propagator and goal."""
        from .ompl_rrt import OMPLRRTConfig, solve_with_ompl

        space_cfg = OMPLRRTConfig(min_steps=cfg.min_steps, max_steps=cfg.max_steps,
                                  goal_bias=cfg.goal_bias, margin=cfg.margin, headroom=cfg.headroom)

        def make(oc, si):
            planner = oc.SST(si)
            planner.setGoalBias(cfg.goal_bias)
            planner.setSelectionRadius(cfg.selection_radius)
            planner.setPruningRadius(cfg.pruning_radius)
            return planner

        res = solve_with_ompl(problem, budget_s, seed, space_cfg, make, "control.SST",
                              stop_at_first_goal_hit=not cfg.anytime)
        res.params = {**res.params, **{k: getattr(cfg, k) for k in
                                       ("selection_radius", "pruning_radius", "anytime")}}
        return res
