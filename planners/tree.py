"""The project's kinodynamic tree-search backbone: RRT with a pluggable action sampler.

One iteration of :class:`RRTBackbone` expands ``batch_size`` nodes at once:

1. draw ``batch_size`` target states: the goal (with probability ``goal_bias``) or a state with a
   position uniform over the map rectangle;
2. select the node to expand for each target (RRT: the nearest node in the planar metric, or in
   a metric that also weighs the heading; with ``guide_pool`` a goal target's node is drawn from
   the nodes nearest the goal along the maze instead, :mod:`planners.guide`);
3. ask the :class:`ActionSampler` for one action sequence per selected node (uniform random
   actions, or DiTree's learned policy);
4. propagate every edge in one batched ``problem.propagate`` call (unless the sampler simulated
   them while it drew them, as the closed-loop policy does: :func:`~planners.samplers.draw_edges`
   then hands over its trajectories, the same states, and the steps are not simulated twice);
5. check every state of every edge with ``problem.is_valid`` and ``problem.goal_reached``: an edge
   that reaches the goal before any invalid state is cut at its first goal state and ends the
   search; an edge with an invalid state is dropped, or cut before it when
   ``keep_valid_prefix`` is set; a valid edge adds its end state as a new node. A node whose
   expansions were dropped ``max_failures`` times is retired from selection
   (:meth:`RRTBackbone.record_failure`).

The budget is a :class:`~planners.base.Deadline`, checked before each phase of an iteration (the
sampler also gets it, for samplers that take long). Time is split by phase with a
:class:`~planners.base.PhaseTimer`. The path is rebuilt by following parent links, and the
concatenated actions are re-simulated from the start (:func:`finish_path`), so the states returned
are exactly what ``problem.propagate`` gives and carry no duplicated edge-boundary states.

The backbone uses only the :class:`~ditree_envs.problem.PlanningProblem` interface, so it works for
any robot. :class:`~planners.sst.SST` is this backbone with another node selection and insertion
rule.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from ditree_envs.problem import PlanningProblem

from .base import Deadline, PhaseTimer, PlanResult, param, params_dict
from .checks import Ranges, check_params
from .guide import GeodesicGuide, footprint_radius
from .nn import NearestNeighbors
from .samplers import draw_edges


# --- the tree ---------------------------------------------------------------------------------
class Tree:
    """Search-tree nodes: state, parent, cost, and the edge (actions, optionally states) into it.

    Node 0 is the root (the start state). Removed nodes (SST pruning) keep their id but lose their
    edge data; ``alive`` tells them apart.
    """

    def __init__(self, root: np.ndarray, action_dim: int, store_edge_states: bool = False):
        n = len(root)
        self.state_dim, self.action_dim = n, int(action_dim)
        self.store_edge_states = bool(store_edge_states)
        cap = 1024
        self.states = np.empty((cap, n))
        self.parent = np.full(cap, -1, dtype=np.intp)
        self.cost = np.zeros(cap)
        self.children = np.zeros(cap, dtype=np.intp)
        self.failures = np.zeros(cap, dtype=np.intp)  # expansions from the node that were dropped
        self.last_action = np.zeros((cap, self.action_dim))  # of the edge into the node (0: root)
        self.alive = np.zeros(cap, dtype=bool)
        self.edge_actions: list[np.ndarray | None] = []
        self.edge_states: list[np.ndarray | None] = []
        self.count = 0     # nodes ever added (ids 0..count-1)
        self.n_alive = 0
        self.add(np.asarray(root, dtype=np.float64), -1, np.zeros((0, self.action_dim)), None, 0.0)

    def __len__(self) -> int:
        return self.n_alive

    def add(self, state: np.ndarray, parent: int, actions: np.ndarray,
            edge_states: np.ndarray | None, cost: float) -> int:
        """Append a node reached from ``parent`` by ``actions``; returns its id."""
        i = self.count
        if i == len(self.states):
            self._grow()
        self.states[i] = state
        self.parent[i] = parent
        self.cost[i] = cost
        self.alive[i] = True
        if parent >= 0:
            self.children[parent] += 1
        self.last_action[i] = actions[-1] if len(actions) else 0.0
        a32 = actions.astype(np.float32)
        if np.array_equal(a32, actions):
            actions = a32  # half the memory, exactly the same numbers (float32 policies, uniform)
        self.edge_actions.append(actions)
        self.edge_states.append(edge_states if self.store_edge_states else None)
        self.count += 1
        self.n_alive += 1
        return i

    def remove(self, i: int) -> None:
        """Delete a leaf node (SST pruning); its id stays, its edge data is dropped."""
        if self.children[i] or not self.alive[i] or i == 0:
            raise ValueError(f"node {i} is not a removable leaf")
        self.alive[i] = False
        self.children[self.parent[i]] -= 1
        self.edge_actions[i] = None
        self.edge_states[i] = None
        self.n_alive -= 1

    def _grow(self) -> None:
        cap = 2 * len(self.states)
        for name in ("states", "parent", "cost", "children", "failures", "alive", "last_action"):
            old = getattr(self, name)
            new = np.empty((cap,) + old.shape[1:], dtype=old.dtype)
            new[:len(old)] = old
            if name == "parent":
                new[len(old):] = -1
            elif name in ("children", "failures", "alive", "cost", "last_action"):
                new[len(old):] = 0
            setattr(self, name, new)

    def incoming_actions(self, nodes) -> np.ndarray:
        """The last action of each node's incoming edge, ``[len(nodes), m]`` (zeros at the root)."""
        nodes = np.asarray(nodes, dtype=np.intp).reshape(-1)
        if len(nodes) and (nodes.min() < 0 or nodes.max() >= self.count):
            raise ValueError(f"node ids {nodes.min()}..{nodes.max()} outside this tree of {self.count} nodes")
        return self.last_action[nodes].copy()

    def path_nodes(self, i: int) -> list[int]:
        """Node ids from the root to ``i``."""
        out = []
        while i >= 0:
            out.append(int(i))
            i = self.parent[i]
        return out[::-1]

    def path_actions(self, i: int) -> np.ndarray:
        """The actions from the root to node ``i``, one per env step, ``[T, m]``."""
        parts = [self.edge_actions[j] for j in self.path_nodes(i)[1:]]
        if not parts:
            return np.zeros((0, self.action_dim))
        return np.concatenate(parts, axis=0).astype(np.float64)

    def planar_edges(self, position) -> np.ndarray:
        """``[E, 2, 2]`` (parent xy, child xy) of the live edges, for plots."""
        ids = np.flatnonzero(self.alive[:self.count])
        ids = ids[self.parent[ids] >= 0]
        xy = position(self.states[:self.count])
        return np.stack([xy[self.parent[ids]], xy[ids]], axis=1)


# --- the sampler protocol ---------------------------------------------------------------------
@dataclass
class SampleContext:
    """What a sampler may use beyond the states and targets.

    Attributes:
        tree: the search tree (e.g. a node's incoming edge, for a policy's state history).
        nodes: the ids of the nodes being expanded, one per row.
        deadline: the planning budget, for samplers that take long.
        guide: the search's :class:`~planners.guide.GeodesicGuide` when it has one (a policy
            then aims its goal rows at the guide's subgoals instead of at the goal).
    """

    tree: Tree
    nodes: np.ndarray
    deadline: Deadline
    guide: Any = None


@runtime_checkable
class ActionSampler(Protocol):
    """Proposes action sequences for tree expansions."""

    def sample(self, problem: PlanningProblem, states: np.ndarray, targets: np.ndarray, *,
               rng: np.random.Generator, context: SampleContext | None = None):
        """``states[K, n]`` to expand towards ``targets[K, n]`` -> ``actions[K, T, m]``.

        ``rng`` and ``context`` are keyword-only: the tree calls ``sample(problem, states,
        targets, rng=rng, context=context)``.

        May instead return ``(actions[K, T, m], lengths[K])`` to give each row its own edge
        length (the first ``lengths[k]`` steps of row ``k`` are used).

        A sampler that simulates its edges while drawing them may also define ``sample_edges``
        (same arguments), returning :class:`~planners.samplers.Edges` with the trajectories,
        ``states[K, T+1, n]`` exactly as ``problem.propagate(states, actions)`` gives them; the
        tree then uses those instead of propagating the edges again.

        A sampler may also define ``feedback(kept)``, called after each batch with True where
        the row's edge entered the tree (or reached the goal), for the batch's first
        ``len(kept)`` rows (all K, unless a goal ended the search within the batch), and
        ``reset()``, called at the start of each search (an adaptive sampler learns from these).
        """


# --- the metric -------------------------------------------------------------------------------
def metric_features(problem: PlanningProblem, states: np.ndarray, heading_weight: float = 0.0) -> np.ndarray:
    """Features whose Euclidean distance is the planner's metric: the planar position, plus
    ``heading_weight * (cos, sin)`` of the heading when the weight is positive and the robot
    has a heading."""
    xy = problem.robot.position(states)
    heading = getattr(problem.robot, "heading", None)
    if heading_weight <= 0 or heading is None:
        return np.ascontiguousarray(xy, dtype=np.float64)
    h = heading(states)
    return np.concatenate([xy, heading_weight * np.stack([np.cos(h), np.sin(h)], axis=-1)], axis=-1)


# --- the backbone -----------------------------------------------------------------------------
@dataclass
class BackboneConfig:
    """Tunables shared by the tree planners built on :class:`RRTBackbone`."""

    goal_bias: float = param(0.15, "probability that an expansion target is the goal instead of "
                                   "a uniform state (the reference implementation's value)")
    batch_size: int = param(8, "expansions per iteration, propagated and checked in one batched "
                               "call (larger = less Python overhead, staler tree within a batch)")
    keep_valid_prefix: bool = param(False, "on a collision keep the edge up to the last valid "
                                           "state instead of dropping it")
    min_prefix_steps: int = param(8, "shortest valid prefix worth keeping as a node")
    heading_weight: float = param(0.0, "metric weight of the heading's (cos, sin) next to the "
                                       "position [m]; 0 = planar (x, y) as in the paper")
    store_edge_states: bool = param(False, "keep every edge's states in the tree (for samplers "
                                           "that read a node's history; costs memory)")
    max_failures: int = param(0, "retire a node from selection once this many expansions from it "
                                 "were dropped (edges into a wall); 0 = never. The root stays")
    margin: float = param(0.0, "clearance [m] every planned state keeps from the walls beyond the "
                               "footprint (0 = may touch); a path with margin survives tracking "
                               "errors, at the cost of narrow passages")
    headroom: float = param(0.0, "share of each actuator state's range (the car's throttle and "
                                 "steering angle) planned states leave unused at either end, for "
                                 "a tracker to correct with (0 = the full range)")
    guide_pool: int = param(0, "goal-biased expansions grow from one of the this-many live nodes "
                               "with the shortest grid path to the goal around the walls "
                               "(planners/guide.py), drawn uniformly, instead of from the node "
                               "nearest the goal in the metric; 0 = the metric's nearest (the paper's)")
    guide_lookahead_m: float = param(0.0, "a policy's edges aimed at the goal aim instead at the point "
                                          "this far along the grid's shortest path to the goal, from "
                                          "each chunk's start [m]; 0 = at the goal (the paper's). "
                                          "Uniform actions ignore it")

    #: Allowed ranges of the numeric tunables (inclusive); subclasses extend it.
    RANGES: ClassVar[Ranges] = {"goal_bias": (0.0, 1.0), "batch_size": (1, None),
                                "min_prefix_steps": (1, None), "heading_weight": (0.0, None),
                                "max_failures": (0, None), "margin": (0.0, None),
                                "headroom": (0.0, 0.95), "guide_pool": (0, None),
                                "guide_lookahead_m": (0.0, None)}

    def __post_init__(self) -> None:
        check_params(self, self.RANGES)


def finish_path(problem: PlanningProblem, actions: np.ndarray, elapsed: float, common: dict) -> PlanResult:
    """Re-simulate ``actions`` from the start, cut at the first goal state, and verify the path.

    The states returned are exactly ``problem.propagate(start, actions)``; a path that is invalid
    or misses the goal on re-simulation is reported as a failure (``extra["resimulation_failed"]``).
    """
    states = problem.propagate(problem.start[None], np.asarray(actions, dtype=np.float64)[None])[0]
    hit = np.flatnonzero(problem.goal_reached(states[1:]))
    if len(hit):
        actions = actions[:hit[0] + 1]
        states = states[:hit[0] + 2]
    ok = len(hit) > 0 and bool(problem.is_valid(states).all())
    common.setdefault("extra", {})
    if not ok:
        common["extra"]["resimulation_failed"] = True
        return PlanResult.failure(problem, **common)
    return PlanResult.solved(problem, states, actions, elapsed, **common)


def first_true(mask: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Per row, the index of the first True among the first ``limit[k]`` entries (else ``limit``)."""
    K, T = mask.shape
    m = mask & (np.arange(T)[None, :] < limit[:, None])
    idx = np.argmax(m, axis=1)
    return np.where(m[np.arange(K), idx], idx, limit)


class RRTBackbone:
    """Kinodynamic RRT over a :class:`PlanningProblem` with a pluggable :class:`ActionSampler`.

    Subclasses change :meth:`select` (which node to expand) and :meth:`insert` (whether and how a
    new edge enters the tree); SST does both.

    Args:
        sampler: proposes the action sequences.
        cfg: a :class:`BackboneConfig` (or a subclass with more tunables).
        implementation: the label stored in each result.
    """

    name = "tree"

    def __init__(self, sampler: ActionSampler, cfg: BackboneConfig,
                 implementation: str = "ditree RRT (numpy)"):
        self.sampler = sampler
        self.cfg = cfg
        self.implementation = implementation

    # --- hooks for subclasses -------------------------------------------------------------
    def reset(self, problem: PlanningProblem, tree: Tree) -> None:
        """Start a new search: the nearest-neighbour index over the tree's nodes."""
        self.problem = problem
        self.tree = tree
        self.retired = 0
        self.nn = NearestNeighbors(self.features(tree.states[:1]).shape[1])
        self.nn.add(self.features(tree.states[:1]))
        self.guide = None
        self.grid_cost = np.zeros(0)  # per node, the guide's distance, filled in as selection needs it
        self.guide_pool = self.cfg.guide_pool or 0  # None (a planner's "robot default") = off
        lookahead = self.cfg.guide_lookahead_m or 0.0
        if self.guide_pool > 0 or lookahead > 0:
            self.guide = GeodesicGuide(problem.maze, problem.goal, footprint_radius(problem.robot),
                                       lookahead_m=lookahead)

    def guided_nodes(self, rng: np.random.Generator, k: int) -> np.ndarray | None:
        """``k`` node ids drawn uniformly from the ``guide_pool`` selectable nodes with the
        shortest grid path to the goal, for the goal-biased expansions (None while no selectable
        node has a known path: the metric's rule then decides)."""
        n = self.tree.count
        known = len(self.grid_cost)
        if known < n:  # the nodes added since the last call
            new = self.guide.cost_to_go(self.problem.robot.position(self.tree.states[known:n]))
            self.grid_cost = np.concatenate([self.grid_cost, new])
        # selectable = still in the index (a node deleted from the tree, SST's, left it first)
        h = np.where(self.nn.alive_mask()[:n], self.grid_cost, np.inf)
        pool = min(self.guide_pool, n)
        best = np.argpartition(h, pool - 1)[:pool] if pool < n else np.arange(n)
        best = best[np.isfinite(h[best])]
        if len(best) == 0:
            return None
        return best[rng.integers(len(best), size=k)]

    def solution_improved(self) -> None:
        """Called each time ``best_cost`` drops (SST retires nodes that can no longer pay)."""

    def run_stats(self) -> dict[str, Any]:
        """Counters a subclass adds to ``PlanResult.extra``."""
        return {}

    def features(self, states: np.ndarray) -> np.ndarray:
        return metric_features(self.problem, states, self.cfg.heading_weight)

    def select(self, target_features: np.ndarray) -> np.ndarray:
        """Node ids to expand, one per target: the nearest node (RRT)."""
        ids, _ = self.nn.nearest(target_features)
        return ids

    def insert(self, parent: int, actions: np.ndarray, edge_states: np.ndarray, edge_cost: float,
               goal: bool) -> int:
        """Add the edge's end state as a node (RRT always does); returns its id or -1.

        ``edge_cost`` is :meth:`edge_cost` of the edge (RRT: its planar length, so a node's cost
        is the benchmark's path length to it).
        """
        end = edge_states[-1]
        i = self.tree.add(end, parent, actions, edge_states, self.tree.cost[parent] + edge_cost)
        self.nn.add(self.features(end[None]))
        return i

    def stop_on_goal(self) -> bool:
        """Whether the first goal hit ends the search (RRT: yes)."""
        return True

    #: What a node's cost measures (:data:`planners.base.COST_METRICS`); :meth:`edge_cost` agrees.
    cost_metric = "length_m"

    def edge_cost(self, steps: np.ndarray, length: np.ndarray) -> np.ndarray:
        """The cost of edges of ``steps`` env steps and ``length`` metres (RRT: the length)."""
        return length

    def improve(self, actions: np.ndarray, cost: float, rng: np.random.Generator,
                deadline: Deadline) -> tuple[np.ndarray, float] | None:
        """An anytime search's chance, between iterations after its first solution, to improve the
        best path (``actions`` from the start, of cost ``cost``) outside the tree; returns a
        cheaper ``(actions, cost)`` whose re-simulated path from the start is valid and reaches
        the goal, or None. The backbone's search does nothing here."""
        return None

    def record_failure(self, node: int) -> None:
        """Count a dropped expansion of ``node``; past ``max_failures`` the node is retired: it
        stays in the tree (its subtree and paths through it are kept) but is never selected again.

        This is the remedy for the nodes a nearest-neighbour rule keeps choosing although nothing
        grows from them: a frontier node against a wall owns a large Voronoi region, and a car
        facing the wall at speed cannot turn away within an edge, so its expansions fail again and
        again. The root is never retired.
        """
        tree = self.tree
        tree.failures[node] += 1
        limit = self.cfg.max_failures or 0
        if limit > 0 and node > 0 and tree.failures[node] >= limit and self.nn.alive(node):
            self.nn.remove(node)
            self.retired += 1

    # --- the search -----------------------------------------------------------------------
    def sample_targets(self, rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``k`` expansion targets and the mask of those that are the goal (``goal_bias``)."""
        problem = self.problem
        targets = problem.sample_states(rng, k)
        to_goal = rng.random(k) < self.cfg.goal_bias
        if to_goal.any():
            goal_xy = np.tile(problem.goal, (int(to_goal.sum()), 1))
            targets[to_goal] = problem.robot.sample_states(rng, goal_xy)
        return targets, to_goal

    def run(self, problem: PlanningProblem, budget_s: float, seed: int) -> PlanResult:
        deadline = Deadline(budget_s)
        rng = np.random.default_rng(seed)
        cfg = self.cfg
        problem = problem.with_margin(cfg.margin).with_headroom(cfg.headroom)
        timer = PhaseTimer()
        tree = Tree(problem.start, problem.action_dim, cfg.store_edge_states)
        self.reset(problem, tree)
        if hasattr(self.sampler, "reset"):
            self.sampler.reset()
        feedback = getattr(self.sampler, "feedback", None)
        K = cfg.batch_size
        iterations = 0
        self.best_cost = float("inf")   # the best solution so far (its actions are copied: SST
        best_actions = None             # may prune a goal node later)
        found_at = float("nan")
        history: list[list[float]] = []  # [elapsed, cost] at each improvement
        while not deadline.expired():
            with timer("sampling"):
                targets, to_goal = self.sample_targets(rng, K)
            with timer("nearest_neighbour"):
                nodes = self.select(self.features(targets))
                guided = self.guided_nodes(rng, int(to_goal.sum())) \
                    if self.guide_pool > 0 and to_goal.any() else None
                if guided is not None:
                    nodes[to_goal] = guided
            starts = tree.states[nodes]
            with timer("sampling"):
                edges = draw_edges(self.sampler, problem, starts, targets, rng=rng,
                                   context=SampleContext(tree, nodes, deadline, self.guide))
            actions = edges.actions
            T = actions.shape[1]
            lengths = np.full(K, T, dtype=np.intp) if edges.lengths is None else edges.lengths
            if deadline.expired():
                break
            with timer("propagation"):  # unless the sampler simulated the edges as it drew them
                traj = edges.trajectories(problem, starts)
            if deadline.expired():
                break
            with timer("collision"):
                edge = traj[:, 1:]
                first_bad = first_true(~problem.is_valid(edge), lengths)
                first_goal = first_true(problem.goal_reached(edge), lengths)
                xy = problem.robot.position(traj)
                run_length = np.cumsum(np.sqrt(((xy[:, 1:] - xy[:, :-1]) ** 2).sum(axis=-1)), axis=1)
                run_cost = self.edge_cost(np.arange(1, T + 1)[None, :], run_length)
            iterations += K
            done = False
            kept = np.zeros(K, dtype=bool)
            looked_at = K  # rows whose outcome is known (fewer when a goal ends the batch)
            for k in range(K):
                fb, fg = int(first_bad[k]), int(first_goal[k])
                goal = fg < fb
                if goal:
                    L = fg + 1
                elif fb == lengths[k]:
                    L = int(lengths[k])
                elif cfg.keep_valid_prefix and fb >= cfg.min_prefix_steps:
                    L = fb
                else:
                    self.record_failure(int(nodes[k]))
                    continue
                kept[k] = True
                with timer("nearest_neighbour"):
                    i = self.insert(int(nodes[k]), actions[k, :L].copy(), edge[k, :L].copy(),
                                    float(run_cost[k, L - 1]), goal)
                if goal and i >= 0 and tree.cost[i] < self.best_cost:
                    now = deadline.elapsed()
                    if best_actions is None:
                        found_at = now
                    self.best_cost, best_actions = float(tree.cost[i]), tree.path_actions(i)
                    history.append([now, self.best_cost])
                    self.solution_improved()
                    if self.stop_on_goal():
                        done, looked_at = True, k + 1
                        break
            if feedback is not None:
                feedback(kept[:looked_at])
            if done:
                break
            if best_actions is not None and not deadline.expired():
                better = self.improve(best_actions, self.best_cost, rng, deadline)
                if better is not None and better[1] < self.best_cost:
                    best_actions, self.best_cost = better[0], float(better[1])
                    history.append([deadline.elapsed(), self.best_cost])
                    self.solution_improved()

        common: dict[str, Any] = dict(
            iterations=iterations, tree_size=len(tree), time_split=dict(timer.totals),
            params=params_dict(cfg), implementation=self.implementation,
            tree=tree.planar_edges(problem.robot.position),
            extra={"nodes_added": tree.count, "nn_rebuilds": self.nn.rebuilds,
                   "expansions_dropped": int(tree.failures[:tree.count].sum()),
                   "nodes_retired": self.retired, **self.run_stats()})
        if not self.stop_on_goal():
            common.update(cost_history=history, cost_metric=self.cost_metric)
        if best_actions is None:
            return PlanResult.failure(problem, **common)
        common["extra"]["solution_cost"] = self.best_cost
        return finish_path(problem, best_actions, found_at, common)
