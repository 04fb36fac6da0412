"""ditree-sst: DiTree's learned sampler on the SST backbone, an anytime planner.

The first solution comes exactly as in DiTree (the same tree rules, sampler and random draws, so
the same path at the same time for the same seed); the search then keeps going until the budget
ends, and the best path only gets cheaper. The cost is the path's duration (``cost="duration_s"``,
time-optimal; ``"length_m"`` minimises planar length). These mechanisms improve it:

* **SST's rules** (:class:`planners.sst.SSTBackbone`), from the first solution on
  (``sst_from_start`` applies them from the start): BestNear selection within
  ``selection_radius``, one active node per witness ball of ``pruning_radius`` (a new node that is
  dearer than its witness's representative is not added; a cheaper one replaces it), and best-cost
  pruning (no node whose cost plus the straight-line time to the goal at the robot's top speed is
  not below the best solution's). At the switch the tree grown so far is thinned by the same
  witness rule (:meth:`DiTreeSSTBackbone.switch_to_sst`; with ``sst_restart`` every node but
  the root is retired instead, and SST's tree grows afresh); nodes are no longer retired for
  dropped expansions after it.
* **Uniform expansions** after the first solution: a ``uniform_share`` of the expansions use
  SST's Monte-Carlo propagation instead of the policy. The policy drives as fast as the expert it
  imitates; for a time-optimal path the tree needs edges at other speeds too.
* **Shortcutting with the policy** (:meth:`DiTreeSSTBackbone.improve`), between tree iterations
  for a ``shortcut_share`` of the time after the first solution: from ``shortcut_batch`` random
  states of the best path the policy is rolled out towards a later path state (or the goal); a
  rollout that, before any collision, reaches the goal or comes within the tolerance of a path
  state further along than the steps it took is spliced in (path prefix + rollout + the rest of
  the path's actions). The spliced path is re-simulated from the start and kept only when it is
  valid, reaches the goal and is cheaper, so the returned path stays exactly what the dynamics
  give.
* **Following with the policy** (``follow_share`` of the shortcut batches; the ant's default):
  a splice needs a rollout level with a path state in every coordinate, which a robot of many
  joints never is. A follow batch instead rolls the policy out from random path states to the
  goal, edge after edge, each aimed ``follow_lookahead_m`` along the path ahead of the point it
  has reached; a rollout that arrives sooner replaces the tail (:meth:`DiTreeSSTBackbone._follow`), after
  the same re-simulation from the start.
* **The improved path joins the tree** (``inject``): each path a shortcut or a follow makes is
  added to the tree as a chain of nodes (one every ``inject_steps`` steps where SST's witness rule
  accepts one), so the tree's later expansions start from the best path's states too, not only
  from its own, dearer branches (off by default: it did not pay on validation).
* **Guided follows** (``follow_guide_share`` of the follow batches; the ant's default 0.5): the
  rows aim at the map heuristic's subgoals, along the maze's shortest route, instead of along
  the path, which is how a path leaves the route its first solution took. With
  ``follow_waste_share`` that share of each batch's rows starts where the path is slow against
  the map heuristic (it takes more steps per metre of the shortest route over the next
  ``follow_lookahead_m`` than on average), not at uniformly drawn path states.
* **Follow batches as beams** (``follow_clone``; the car's and the ant's default): after every edge, a row
  that stopped restarts as a copy of a row still ahead of the path's schedule
  (:func:`clone_rows`), so a good stretch is kept and built on instead of one row having to beat
  the whole tail alone.
* **Perturbing the path's own actions** (``perturb_share`` of the shortcut batches; off by
  default: on the car's validation mazes it stayed within the noise, docs/anytime.md): copies
  of the best path with a random constant offset on a window of its actions are re-simulated
  from the start, and the cheapest that reaches the goal sooner
  and stays valid is kept (:meth:`DiTreeSSTBackbone._perturb`): a local search for the last
  steps of a path that is tight for both the tree's and the policy's edges. With
  ``perturb_patience`` it only starts after that many batches in a row kept nothing, and stops
  again at the next improvement.
* **Optimising the path's own actions** (``optimise_share`` of the shortcut batches; the car's
  default 0.25, chosen on its validation scenarios, docs/anytime.md): a window
  of the best path's actions is handed to the local optimiser of :mod:`planners.local_opt`,
  which drives it in 2-8 % fewer steps to the same state (or into the goal) by
  Levenberg-Marquardt on the robot's dynamics and clearance (:meth:`SSTBackbone._optimise`);
  no learned part, so ``sst`` has the same pass. With ``optimise_patience`` it only runs after
  that many batches in a row kept nothing.
* **A share that follows the pay-off** (``shortcut_patience``; off by default: it did not pay
  on the car's validation mazes):
  the shortcut pass's time is a ledger (:class:`TimeShare`); after that many batches in a row
  that keep nothing its share halves, and a kept path or a cheaper path from the tree restores
  it, so a locally tight path hands its time back to the tree.
* **Policies of their own** (``shortcut_checkpoint``, ``sst_checkpoint``; unset by default): the
  shortcut and follow rollouts, and the tree's policy expansions after the switch, may drive
  another policy than the one that found the first path (one trained on faster experts, say;
  measured on the car's validation mazes and not adopted, docs/anytime.md).
* ``anytime=False`` stops at the first solution (then ditree-sst is DiTree on SST's tree rules).

Every improvement is recorded in ``PlanResult.cost_history`` (``[t, cost]``); ``extra`` counts the
shortcut attempts and acceptances. Tunables left unset take the robot's DiTree defaults, and its
``ditree-sst`` ones (the radii) from the robot registry.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from ditree_envs.problem import PlanningProblem, arc_length

from .base import Deadline, PlanResult, param, resolve_robot_defaults
from .checks import Ranges, check_file, policy_names
from .ditree import DiTree, DiTreeConfig
from .nn import NearestNeighbors
from .samplers import MixtureSampler, UniformSampler, draw_edges
from .sst import SSTBackbone, TimeShare, check_cost
from .tree import RRTBackbone


@dataclass
class DiTreeSSTConfig(DiTreeConfig):
    """DiTree's tunables plus SST's radii, the objective and the shortcutting pass."""

    selection_radius: float | None = param(None, "SST's δ_BN [m]: the cheapest active node within "
                                                 "this radius of the target is expanded; None: "
                                                 "the robot's default")
    pruning_radius: float | None = param(None, "SST's δ_s [m]: one active node per witness ball "
                                               "of this radius; None: the robot's default")
    anytime: bool = param(True, "use the whole budget to improve the first solution (False: "
                                "stop at the first solution)")
    cost: str = param("duration_s", "the objective: 'duration_s' (path duration) or 'length_m' "
                                    "(planar path length)")
    sst_from_start: bool = param(False, "use SST's selection and pruning from the start (False: "
                                        "DiTree's nearest-node rule until the first solution, so "
                                        "the first path comes as fast as DiTree's, then SST's)")
    uniform_share: float | None = param(None, "after the first solution, the share of expansions "
                                              "that use SST's Monte-Carlo propagation (one "
                                              "uniform random action held for edge_steps/8.."
                                              "edge_steps steps) instead of the tree's sampler: "
                                              "uniform edges drive at any speed, the policy as "
                                              "fast as its expert; None: the robot's default "
                                              "(1.0 where it has none)")
    shortcut: bool = param(True, "after the first solution, splice policy rollouts between path "
                                 "states into the best path when they are valid and cheaper")
    shortcut_share: float | None = param(None, "share of the time after the first solution "
                                               "spent shortcutting (the rest grows the tree); "
                                               "None: the robot's default (0.25 where it has "
                                               "none)")
    shortcut_batch: int = param(16, "policy rollouts per shortcut attempt (one batched call)")
    shortcut_goal_share: float = param(0.25, "share of shortcut rollouts aimed at the goal "
                                             "rather than at a later path state")
    shortcut_tol_m: float = param(0.05, "a rollout joins the path where its position is this "
                                        "close to a later path state's [m]")
    shortcut_tol: float = param(0.1, "... and every state coordinate is within this many of that "
                                     "coordinate's standard deviations along the path")
    follow_share: float | None = param(None, "share of the shortcut batches that drive the rest of "
                                             "the path anew instead of splicing: the policy "
                                             "follows the path's own positions, follow_lookahead_m "
                                             "ahead, to the goal, and a rollout that gets there "
                                             "sooner replaces the path's tail (no state need "
                                             "match, which a robot of many joints never does); "
                                             "None: the robot's default")
    follow_lookahead_m: float | None = param(None, "how far along the path, from the point a "
                                                   "follow rollout has reached, its target lies "
                                                   "[m]; None: the robot's default")
    follow_guide_share: float | None = param(None, "share of the follow batches that aim at the "
                                                   "map heuristic's subgoals (guide_lookahead_m "
                                                   "along the maze's shortest route) instead of "
                                                   "along the path: a way onto a shorter route "
                                                   "than the path's; needs the map heuristic; "
                                                   "None: the robot's default (0 where it has "
                                                   "none)")
    follow_guide_lookahead_m: float = param(0.0, "how far along the map heuristic's route a "
                                                 "guided follow's subgoal lies [m]; 0: "
                                                 "guide_lookahead_m (the tree's)")
    follow_waste_share: float | None = param(None, "share of each follow batch's rows that "
                                                   "start where the path wastes time against "
                                                   "the map heuristic: at path states drawn in "
                                                   "proportion to how many more steps than the "
                                                   "path's average pace it takes for the "
                                                   "shortest-route progress of its next "
                                                   "follow_lookahead_m (needs guide_lookahead_m "
                                                   "or guide_pool); the rest start at uniform "
                                                   "path states; None: the robot's default (0 "
                                                   "where it has none)")
    follow_clone: bool | None = param(None, "a follow batch as a beam: after every edge each row "
                                            "that stopped (a collision, behind the path's "
                                            "schedule, strayed, too late) is replaced by a copy "
                                            "of a row still at least level with the path (state, "
                                            "actions so far and start; the better half by lead, "
                                            "in turn), which then draws its own policy samples, "
                                            "so a good start compounds instead of one row having "
                                            "to beat the whole tail alone; None: the robot's "
                                            "default (off where it has none)")
    follow_action_offset: tuple[float, ...] | None = param(
        None, "the largest constant offset added to a follow rollout's policy actions, one "
              "entry per action coordinate as a fraction of its range; each row draws a "
              "uniform fraction of it, so a batch spans the policy itself to the full offset "
              "(the car's throttle rate: a policy that drives faster than the expert it "
              "imitates, which a time-optimal path does); None: the robot's default (no "
              "offset where it has none)")
    shortcut_checkpoint: str = param("", "the policy the shortcut and follow rollouts drive with "
                                         "(a checkpoint path or a shipped name, as checkpoint); "
                                         "'' the tree's own. A policy trained on faster experts "
                                         "can straighten and speed up a path the tree's policy "
                                         "found, while the tree keeps the policy that finds "
                                         "first paths fastest")
    sst_checkpoint: str = param("", "the policy the tree's own policy expansions (the 1 - "
                                    "uniform_share of them) drive with after the first "
                                    "solution, with the tree's goal bias, edge and receding "
                                    "horizon; '' the sampler that found the first solution")
    informed: bool | None = param(None, "SST's best-cost pruning with the maze's shortest route "
                                        "(a grid lower bound) instead of the straight line, and "
                                        "the active nodes that can no longer lead to a cheaper "
                                        "solution retired each time the best cost drops; None: "
                                        "the robot's default (False where it has none)")
    sst_restart: bool = param(False, "at the first solution, retire DiTree's tree (its nodes are "
                                     "never selected again) and grow SST's from the root, with "
                                     "the first solution's cost as the best-cost bound")
    inject: bool | None = param(None, "add each path the shortcuts or follows make to the tree, "
                                      "as a chain of nodes under SST's witness rule, so the tree "
                                      "grows from the best path's states and not only from its "
                                      "own; None: the robot's default (False where it has "
                                      "none: on the car's and the ant's validation scenarios "
                                      "it did not pay, docs/anytime.md)")
    inject_steps: int = param(0, "env steps between the injected nodes; 0: edge_steps / 8 (the "
                                 "shortest Monte-Carlo edge)")
    perturb_share: float | None = param(None, "share of the shortcut pass's batches that perturb "
                                              "the best path's own actions instead: perturb_batch "
                                              "copies, each with a constant random offset on a "
                                              "window of at most perturb_window steps, re-simulated "
                                              "from the start; the cheapest valid one that reaches "
                                              "the goal sooner is kept (a local search that needs "
                                              "neither the policy nor a rejoining state); None: "
                                              "the robot's default (0 where it has none)")
    perturb_patience: int = param(0, "perturbation batches only after this many shortcut, "
                                     "follow or perturbation batches in a row that kept no path "
                                     "(until one keeps a path): the policy's batches first after "
                                     "every improvement, the local search once they stop paying; "
                                     "0: perturb_share of the batches at any time")
    perturb_batch: int = param(64, "perturbed copies of the path per perturbation batch")
    perturb_sigma: float = param(0.05, "standard deviation of a perturbation's offset, as a "
                                       "fraction of each action's range")
    perturb_window: int = param(64, "the longest window of env steps a perturbation offsets")
    optimise_share: float | None = param(None, "share of the shortcut pass's batches that hand a "
                                               "window of the best path's own actions to a local "
                                               "optimiser instead (planners/local_opt.py: the "
                                               "window driven in 2-8 % fewer steps to the same "
                                               "state, or into the goal, by Levenberg-Marquardt "
                                               "on the robot's dynamics and clearance; no "
                                               "learned part); needs cheap batched propagation; "
                                               "None: the robot's default (0 where it has none)")
    optimise_patience: int = param(0, "optimisations only after this many shortcut, follow or "
                                      "optimisation batches in a row that kept no path (as "
                                      "perturb_patience); 0: optimise_share of the batches at "
                                      "any time")
    optimise_window: int = param(64, "the longest window of env steps one optimisation replaces")
    optimise_iters: int = param(25, "Levenberg-Marquardt iterations per optimisation")
    shortcut_patience: int = param(0, "shortcut or follow batches in a row that keep no path "
                                      "before the shortcut share halves (to no less than "
                                      "1/16 of shortcut_share); a kept path, or a cheaper one "
                                      "from the tree, restores it; 0: a fixed share")

    RANGES: ClassVar[Ranges] = {**DiTreeConfig.RANGES, "selection_radius": (0.0, None),
                                "pruning_radius": (0.0, None), "shortcut_share": (0.0, 1.0),
                                "uniform_share": (0.0, 1.0),
                                "shortcut_batch": (1, None), "shortcut_goal_share": (0.0, 1.0),
                                "shortcut_tol_m": (0.0, None), "shortcut_tol": (0.0, None),
                                "follow_share": (0.0, 1.0), "follow_lookahead_m": (0.0, None),
                                "follow_guide_share": (0.0, 1.0), "follow_guide_lookahead_m": (0.0, None),
                                "follow_waste_share": (0.0, 1.0),
                                "inject_steps": (0, None), "shortcut_patience": (0, None),
                                "perturb_share": (0.0, 1.0), "perturb_batch": (1, None),
                                "perturb_patience": (0, None),
                                "perturb_sigma": (0.0, None), "perturb_window": (1, None),
                                "optimise_share": (0.0, 1.0), "optimise_window": (2, None),
                                "optimise_iters": (1, None), "optimise_patience": (0, None)}

    def __post_init__(self) -> None:
        super().__post_init__()
        check_cost(self)
        check_file(self, "shortcut_checkpoint", policy_names())
        check_file(self, "sst_checkpoint", policy_names())
        off = self.follow_action_offset
        if off is not None:
            try:
                off = tuple(float(x) for x in off)
            except (TypeError, ValueError):
                raise ValueError(f"follow_action_offset must be a list of numbers (one per action "
                                 f"coordinate, fractions of its range), got {off!r}") from None
            if not all(math.isfinite(x) and -1.0 <= x <= 1.0 for x in off):
                raise ValueError(f"follow_action_offset must hold fractions in [-1, 1], got {off!r}")
            self.follow_action_offset = off


#: The values of the per-robot shares for a robot whose registry entry has none.
FALLBACKS = {"follow_share": 0.0, "uniform_share": 1.0, "shortcut_share": 0.25, "inject": False,
             "follow_guide_share": 0.0, "perturb_share": 0.0, "follow_waste_share": 0.0,
             "follow_action_offset": (), "informed": False, "follow_clone": False,
             "optimise_share": 0.0}


def with_fallbacks(cfg: DiTreeSSTConfig) -> DiTreeSSTConfig:
    """``cfg`` with :data:`FALLBACKS` for the shares still unset (None)."""
    return replace(cfg, **{k: v for k, v in FALLBACKS.items() if getattr(cfg, k) is None})


def check_guided_follows(cfg: DiTreeSSTConfig) -> None:
    """Guided follows aim at the map heuristic's subgoals (they need ``guide_lookahead_m``), and
    waste-drawn follow starts measure the path against its cost-to-go (they need the heuristic:
    ``guide_lookahead_m`` or ``guide_pool``)."""
    if cfg.follow_guide_share and not (cfg.guide_lookahead_m or 0) > 0:
        raise ValueError(f"follow_guide_share={cfg.follow_guide_share} needs the map heuristic's "
                         "subgoals: set guide_lookahead_m > 0 (or follow_guide_share=0)")
    if cfg.follow_waste_share and not ((cfg.guide_lookahead_m or 0) > 0 or (cfg.guide_pool or 0) > 0):
        raise ValueError(f"follow_waste_share={cfg.follow_waste_share} measures the path against "
                         "the map heuristic: set guide_lookahead_m > 0 or guide_pool > 0 (or "
                         "follow_waste_share=0)")


class DiTreeSSTBackbone(SSTBackbone):
    """SST's tree rules with a learned sampler, plus policy shortcutting of the best path.

    Args:
        sampler: the tree's action sampler (DiTree's, possibly adaptive).
        cfg: a :class:`DiTreeSSTConfig` with the robot's defaults resolved.
        shortcut_sampler: the flow-policy sampler the shortcuts roll out (its goal bias 0: the
            targets are chosen here), or None for no shortcutting.
        sst_sampler: the sampler of the tree's policy expansions after the switch (None: the
            tree's ``sampler`` throughout).
    """

    def __init__(self, sampler, cfg: DiTreeSSTConfig, shortcut_sampler=None, sst_sampler=None):
        cfg = with_fallbacks(cfg)
        check_guided_follows(cfg)
        edge = int(cfg.edge_steps or 64)
        self.mixture = MixtureSampler(sampler, UniformSampler(edge, edge, max(1, edge // 8)), 0.0)
        self.tree_sampler, self.sst_sampler = sampler, sst_sampler
        self.inject_steps = int(cfg.inject_steps or max(1, edge // 8))
        super().__init__(cfg, sampler=self.mixture, implementation="ditree SST + flow policy")
        self.shortcut_sampler = shortcut_sampler if cfg.shortcut else None

    def reset(self, problem: PlanningProblem, tree) -> None:
        self.mixture.first = self.tree_sampler   # the first solution's sampler again
        super().reset(problem, tree)
        self.sst_on = False
        self.mixture.fraction = 0.0   # the tree's own sampler alone until the switch
        if self.cfg.sst_from_start:
            self.switch_to_sst()
        off = self.cfg.follow_action_offset
        if off and len(off) != problem.action_dim:
            raise ValueError(f"follow_action_offset has {len(off)} entries; the robot's actions "
                             f"have {problem.action_dim} coordinates")
        self.time_share = TimeShare(self.cfg.shortcut_share, self.cfg.shortcut_patience)
        self.optimise_ledger = None   # optimisations are shortcut batches, on the ledger above
        self._seen_cost = np.inf   # the best cost after the last pass: a lower one is the tree's
        self.shortcut_stats.update({"shortcut_batches": 0, "shortcut_candidates": 0,
                                    "shortcuts_kept": 0, "follow_batches": 0, "follows_kept": 0,
                                    "guided_follows": 0, "nodes_injected": 0, "perturb_batches": 0,
                                    "perturbs_kept": 0, "waste_starts": 0, "follow_clones": 0})

    def stop_on_goal(self) -> bool:
        return not self.cfg.anytime

    # --- DiTree's rules until the first solution, SST's after it -------------------------------
    def select(self, target_features: np.ndarray) -> np.ndarray:
        if not self.sst_on:
            return RRTBackbone.select(self, target_features)
        return super().select(target_features)

    def insert(self, parent: int, actions: np.ndarray, edge_states: np.ndarray, edge_cost: float,
               goal: bool) -> int:
        if not self.sst_on:
            return RRTBackbone.insert(self, parent, actions, edge_states, edge_cost, goal)
        return super().insert(parent, actions, edge_states, edge_cost, goal)

    def record_failure(self, node: int) -> None:
        if self.sst_on:  # SST's witnesses decide which nodes stay active, not dropped expansions
            self.tree.failures[node] += 1
            return
        super().record_failure(node)

    def switch_to_sst(self) -> None:
        """Apply SST's rules to the tree grown so far: cheapest first, every active node becomes
        the representative of a new witness unless a cheaper one lies within ``pruning_radius``,
        in which case it is deactivated (and deleted with its inactive ancestors once leaves)."""
        self.sst_on = True
        self.mixture.fraction = self.cfg.uniform_share
        if self.sst_sampler is not None:
            self.mixture.first = self.sst_sampler
        tree = self.tree
        ids = np.flatnonzero(tree.alive[:tree.count])
        ids = np.array([i for i in ids if self.nn.alive(int(i))], dtype=np.intp)
        if self.cfg.sst_restart:
            for i in ids[ids > 0]:
                self.nn.remove(int(i))
            ids = ids[ids == 0]
        ids = ids[np.argsort(tree.cost[ids], kind="stable")]
        self.witnesses = NearestNeighbors(self.nn.dim)
        self.rep = []
        feats = self.features(tree.states[ids])
        for i, f in zip(ids, feats):
            if len(self.rep):
                _, d = self.witnesses.nearest(f[None])
                if d[0] <= self.cfg.pruning_radius:
                    self._deactivate(int(i))
                    continue
            self.witnesses.add(f[None])
            self.rep.append(int(i))
        self.solution_improved()   # the nodes that cannot pay any more, with ``informed``

    def solution_improved(self) -> None:
        if self.sst_on:   # DiTree's rules keep every node until the switch
            super().solution_improved()

    def improve(self, actions: np.ndarray, cost: float, rng: np.random.Generator,
                deadline: Deadline):
        if not self.sst_on:
            self.switch_to_sst()
        if self.shortcut_sampler is None or len(actions) < 2:
            return None
        ledger = self.time_share
        if cost < self._seen_cost and np.isfinite(self._seen_cost):
            ledger.restore()   # the tree found a cheaper path: shortcuts have a new one to work on
        self._seen_cost = cost
        if not ledger.may_run(deadline.elapsed()):
            return None
        t0, better = time.perf_counter(), None
        try:
            share, p = self.cfg.follow_share, self.cfg.perturb_share  # never None: with_fallbacks
            o = self.cfg.optimise_share
            if ledger.misses < self.cfg.perturb_patience:
                p = 0.0   # the policy's batches have not stopped paying yet
            if ledger.misses < self.cfg.optimise_patience:
                o = 0.0
            if p > 0 and (p >= 1 or rng.random() < p):   # no draw when never or always
                better = self._perturb(actions, cost, rng)
            elif o > 0 and (o >= 1 or rng.random() < o):
                better = self._optimise(actions, cost, rng, deadline)
            elif share > 0 and (share >= 1 or rng.random() < share):
                g = self.cfg.follow_guide_share
                guided = g > 0 and (g >= 1 or rng.random() < g)
                better = self._follow(actions, cost, rng, deadline, guided)
            else:
                better = self._shortcut(actions, cost, rng, deadline)
            if better is not None and self.cfg.inject:
                self._inject(*better)
            return better
        finally:
            ledger.ran(time.perf_counter() - t0, better is not None)
            if better is not None:
                self._seen_cost = better[1]

    def _inject(self, actions: np.ndarray, cost: float) -> None:
        """Add the path of ``actions`` (whose states :meth:`_accept` left in ``self._path``) to
        the tree, a node every ``inject_steps`` env steps, each through SST's :meth:`insert`
        (witness and best-cost pruning, with the best cost not yet lowered to ``cost``). Where
        the rules reject a node (a cheaper node already represents its witness ball, as the root
        does for the first steps from rest), the edge from the last node added runs on to the next
        node they accept."""
        states, T, step = self._path, len(actions), self.inject_steps
        parent, lo = 0, 0
        for hi in list(range(step, T, step)) + [T]:
            edge = states[lo + 1:hi + 1]
            node = self.insert(parent, actions[lo:hi].copy(), edge.copy(),
                               self.path_cost(states[lo:hi + 1], actions[lo:hi]), hi == T)
            if node >= 0:
                self.shortcut_stats["nodes_injected"] += 1
                parent, lo = node, hi

    def _shortcut(self, actions: np.ndarray, cost: float, rng: np.random.Generator,
                  deadline: Deadline):
        """One batch of policy rollouts from the best path; the cheapest valid splice, or None."""
        problem, cfg = self.problem, self.cfg
        path = self._path_states(actions)
        T = len(actions)
        K = cfg.shortcut_batch
        E = self.shortcut_sampler.edge_steps
        starts_i = rng.integers(0, T - 1, K)
        ahead = starts_i + rng.integers(E // 2, 3 * E + 1, K)
        to_goal = (rng.random(K) < cfg.shortcut_goal_share) | (ahead >= T)
        targets = problem.robot.position(path[np.minimum(ahead, T)])
        targets[to_goal] = problem.goal
        prev = np.where((starts_i > 0)[:, None], actions[np.maximum(starts_i - 1, 0)], 0.0)
        edges = draw_edges(self.shortcut_sampler, problem, path[starts_i], targets, rng=rng,
                           prev_actions=prev)
        if deadline.expired():
            return None
        roll_actions = edges.actions
        roll = edges.trajectories(problem, path[starts_i])[:, 1:]       # [K, E, n]
        bad = ~problem.is_valid(roll)
        goal = problem.goal_reached(roll)
        self.shortcut_stats["shortcut_batches"] += 1
        candidates = []   # (new step count, start index, rollout row, rollout steps, rejoin index)
        xy_path = problem.robot.position(path)
        scale = path.std(axis=0) + 1e-6
        roll_xy = problem.robot.position(roll)
        for k in range(K):
            i = int(starts_i[k])
            fb = int(np.argmax(bad[k])) if bad[k].any() else E
            fg = int(np.argmax(goal[k])) if goal[k].any() else E
            if fg < fb and i + fg + 1 < T:
                candidates.append((i + fg + 1, i, k, fg + 1, T))
            if fb == 0:
                continue
            # rollout step t (state roll[k, t]) rejoining path state j saves j - i - (t + 1) steps
            d = np.linalg.norm(roll_xy[k, :fb, None, :] - xy_path[None, i + 1:, :], axis=-1)
            t_idx, j_off = np.nonzero(d <= cfg.shortcut_tol_m)
            if not len(t_idx):
                continue
            j = i + 1 + j_off
            gain = j - i - (t_idx + 1)
            ok = gain > 0
            if not ok.any():
                continue
            t_idx, j, gain = t_idx[ok], j[ok], gain[ok]
            close = (np.abs(roll[k, t_idx] - path[j]) <= cfg.shortcut_tol * scale).all(axis=1)
            if close.any():
                best = int(np.argmax(np.where(close, gain, -1)))
                t, jj = int(t_idx[best]), int(j[best])
                candidates.append((T - int(gain[best]), i, k, t + 1, jj))
        self.shortcut_stats["shortcut_candidates"] += len(candidates)
        for _, i, k, n_roll, j in sorted(candidates)[:3]:
            better = self._accept(np.concatenate([actions[:i], roll_actions[k, :n_roll], actions[j:]]),
                                  cost, "shortcuts_kept")
            if better is not None:
                return better
        return None

    def _perturb(self, actions: np.ndarray, cost: float, rng: np.random.Generator):
        """One batch of perturbed copies of the best path's actions (a constant offset of
        ``perturb_sigma`` times each action's range, drawn per copy, on a random window of at
        most ``perturb_window`` steps), all re-simulated from the start in one call; the cheapest
        that stays valid until it reaches the goal, after :meth:`_accept`, or None. A converged
        path is locally tight for the tree's and the policy's edges; a small change of its own
        actions can still arrive a few steps sooner."""
        problem, cfg = self.problem, self.cfg
        T, K = len(actions), cfg.perturb_batch
        lo, hi = problem.action_low, problem.action_high
        first = rng.integers(0, T, K)
        width = rng.integers(1, cfg.perturb_window + 1, K)
        steps = np.arange(T)
        window = (steps >= first[:, None]) & (steps < (first + width)[:, None])          # [K, T]
        offset = rng.normal(0.0, cfg.perturb_sigma, (K, len(lo))) * (hi - lo)
        new = np.clip(actions[None] + window[..., None] * offset[:, None], lo, hi)      # [K, T, m]
        states = problem.propagate(np.repeat(problem.start[None], K, axis=0), new)[:, 1:]
        self.shortcut_stats["perturb_batches"] += 1
        goal, bad = problem.goal_reached(states), ~problem.is_valid(states)
        fg = np.where(goal.any(axis=1), np.argmax(goal, axis=1), T)
        fb = np.where(bad.any(axis=1), np.argmax(bad, axis=1), T)
        rows = np.flatnonzero((fg < fb) & (fg + 1 < T))    # valid up to a goal state, sooner
        if not len(rows):
            return None
        costs = [self.path_cost(np.concatenate([problem.start[None], states[k, :fg[k] + 1]]),
                                new[k, :fg[k] + 1]) for k in rows]
        k = int(rows[int(np.argmin(costs))])
        return self._accept(new[k, :fg[k] + 1], cost, "perturbs_kept")

    def _follow(self, actions: np.ndarray, cost: float, rng: np.random.Generator,
                deadline: Deadline, guided: bool = False):
        """One batch of policy rollouts that drive the rest of the best path anew, from
        ``shortcut_batch`` random path states to the goal, each aiming ``follow_lookahead_m``
        along the path ahead of the point it has reached; the one that arrives in the fewest
        steps, fewer than the path's, replaces the path's tail (after :meth:`_accept`), or None.

        A row stops at a collision, once it is more than one edge behind the path's own schedule
        (it took more steps than the path needed to the point it reached), once it strays
        farther than the lookahead from the path, or once it can no longer arrive sooner.

        ``guided`` rows aim at the map heuristic's subgoals instead (the maze's shortest route to
        the goal, which the path may not take), and stop at a collision, once they can no longer
        arrive sooner, or after an edge that brought them no nearer the goal along that route.

        With ``follow_clone`` the batch is a beam: after every edge the rows that stopped restart
        as copies of rows ahead of the path's schedule (:func:`clone_rows`; the lead is in steps,
        or for guided rows in metres of the route nearer the goal than the path was after as
        many steps)."""
        problem, cfg = self.problem, self.cfg
        path = self._path_states(actions)
        T, K, E = len(actions), cfg.shortcut_batch, self.shortcut_sampler.edge_steps
        L = float(cfg.follow_lookahead_m)
        xy_path = problem.robot.position(path)
        arc = arc_length(xy_path)
        # the heuristic's cost-to-go of every path state, where the waste draw or guided rows need it
        to_go_path = (self.guide.cost_to_go(xy_path) if self.guide is not None
                      and (guided or cfg.follow_waste_share) else None)
        start_i = self._follow_starts(to_go_path, arc, T, K, L, rng)
        state = path[start_i].copy()
        prev = np.where((start_i > 0)[:, None], actions[np.maximum(start_i - 1, 0)], 0.0)
        reached = start_i.copy()      # the path index each row has come level with
        taken = np.zeros(K, dtype=np.intp)
        chunks: list[list[np.ndarray]] = [[] for _ in range(K)]
        alive = np.ones(K, dtype=bool)
        best_steps, best_row = T, -1
        offset = None   # each row's constant action offset: a uniform fraction of the largest
        if cfg.follow_action_offset:
            offset = (rng.random(K)[:, None] * np.asarray(cfg.follow_action_offset)
                      * (problem.action_high - problem.action_low))
        self.shortcut_stats["follow_batches"] += 1
        if guided:
            self.shortcut_stats["guided_follows"] += 1
            to_go = to_go_path[start_i]
        while alive.any() and not deadline.expired():
            rows = np.flatnonzero(alive)
            if guided:
                targets = self.guide.subgoal(problem.robot.position(state[rows]),
                                             cfg.follow_guide_lookahead_m or None)
            else:
                ahead = np.searchsorted(arc, arc[reached[rows]] + L)
                targets = np.where((ahead > T)[:, None], problem.goal, xy_path[np.minimum(ahead, T)])
            kw = {} if offset is None else {"action_offset": offset[rows]}
            edges = draw_edges(self.shortcut_sampler, problem, state[rows], targets, rng=rng,
                               prev_actions=prev[rows], **kw)
            traj = edges.trajectories(problem, state[rows])
            bad = ~problem.is_valid(traj[:, 1:])
            goal = problem.goal_reached(traj[:, 1:])
            ends = problem.robot.position(traj[:, -1])
            ends_to_go = self.guide.cost_to_go(ends) if guided else None
            for r, k in enumerate(rows):
                fb = int(np.argmax(bad[r])) if bad[r].any() else E
                fg = int(np.argmax(goal[r])) if goal[r].any() else E
                if fg < fb:
                    steps = int(start_i[k] + taken[k] + fg + 1)
                    if steps < best_steps:
                        chunks[k].append(edges.actions[r, :fg + 1])
                        best_steps, best_row = steps, int(k)
                    alive[k] = False
                    continue
                taken[k] += E
                chunks[k].append(edges.actions[r])
                if guided:
                    alive[k] = (fb == E and ends_to_go[r] < to_go[k]
                                and start_i[k] + taken[k] < best_steps)
                    to_go[k] = ends_to_go[r]
                    continue
                here = arc[reached[k]]   # the path points from here to 3 lookaheads on (arc is sorted)
                window = np.arange(np.searchsorted(arc, here, "left"),
                                   np.searchsorted(arc, here + 3 * L, "right"))
                d = np.linalg.norm(xy_path[window] - ends[r], axis=-1)
                reached[k] = window[int(np.argmin(d))]
                alive[k] = (fb == E and d.min() <= L and taken[k] <= reached[k] - start_i[k] + E
                            and start_i[k] + taken[k] < best_steps)
            state[rows], prev[rows] = traj[:, -1], edges.actions[:, -1]
            if cfg.follow_clone:
                # steps ahead of the path's schedule; guided: metres of route nearer the goal than
                # the path was after as many steps
                lead = (to_go_path[np.minimum(start_i + taken, T)] - to_go if guided
                        else reached - start_i - taken)
                for d, s in clone_rows(alive, lead, keep=best_row):
                    start_i[d], taken[d], reached[d] = start_i[s], taken[s], reached[s]
                    state[d], prev[d], chunks[d], alive[d] = state[s], prev[s], list(chunks[s]), True
                    if guided:
                        to_go[d] = to_go[s]
                    if offset is not None:
                        offset[d] = offset[s]
                    self.shortcut_stats["follow_clones"] += 1
        if best_row < 0:
            return None
        i = int(start_i[best_row])
        return self._accept(np.concatenate([actions[:i]] + chunks[best_row]), cost, "follows_kept")

    def _follow_starts(self, to_go_path: np.ndarray | None, arc: np.ndarray, T: int, K: int,
                       L: float, rng: np.random.Generator) -> np.ndarray:
        """``K`` path indices in ``[0, T - 1)`` for a follow batch's rows: uniform, except that
        ``follow_waste_share`` of them are drawn in proportion to the path's waste ahead of each
        state (see :func:`path_waste`; ``to_go_path``: the heuristic's cost-to-go of each path
        state, None without a heuristic), where there is any."""
        start = rng.integers(0, T - 1, K)
        n = int(round(self.cfg.follow_waste_share * K))
        if n == 0 or to_go_path is None:
            return start
        w = path_waste(to_go_path, arc, L)[:T - 1]
        if w.sum() > 0:
            start[:n] = rng.choice(T - 1, size=n, p=w / w.sum())
            self.shortcut_stats["waste_starts"] += n
        return start


def clone_rows(alive: np.ndarray, lead: np.ndarray, keep: int = -1) -> list[tuple[int, int]]:
    """The ``(dead, source)`` pairs of a follow beam's resampling step: every row that is not
    ``alive`` (except ``keep``, the row whose actions hold the best arrival so far) takes the
    place of a live row whose ``lead`` on the path's schedule is finite and at least 0, from the
    better half of those by lead (at least one), in turn from the best. No pairs when no live
    row is level with the path (a lead the map heuristic cannot tell, infinite or NaN, is no
    lead)."""
    live = np.flatnonzero(alive & np.isfinite(lead) & (lead >= 0))
    dead = [int(d) for d in np.flatnonzero(~alive) if d != keep]
    if not len(live) or not dead:
        return []
    best = live[np.argsort(-lead[live], kind="stable")][:max(1, -(-len(live) // 2))]
    return [(d, int(best[i % len(best)])) for i, d in enumerate(dead)]


def path_waste(to_go: np.ndarray, arc: np.ndarray, lookahead_m: float) -> np.ndarray:
    """Per path state ``i`` (``to_go[T + 1]``: the map heuristic's cost-to-go of each state;
    ``arc``: the path's arc length), how many steps more than the path's average pace the path
    takes from ``i`` over its next ``lookahead_m`` of arc, measured in shortest-route progress:
    ``sum_j (1 - c * (to_go[j] - to_go[j + 1]))`` over those steps, ``c`` the path's steps per
    metre of route progress overall, clipped at 0. A step whose cost-to-go is unknown counts
    as being at the average pace."""
    to_go = np.asarray(to_go, dtype=np.float64)
    T = len(to_go) - 1
    with np.errstate(invalid="ignore"):   # inf - inf: a step between two unknown states
        progress = to_go[:-1] - to_go[1:]
    known = np.isfinite(progress)
    progress = np.where(known, progress, 0.0)
    total = progress.sum()
    if T < 1 or not total > 0:
        return np.zeros(T + 1)
    pace = T / total
    waste = np.where(known, 1.0 - pace * progress, 0.0)
    cum = np.concatenate([[0.0], np.cumsum(waste)])
    end = np.minimum(np.searchsorted(arc, arc + lookahead_m, "right") - 1, T)
    end = np.maximum(end, np.arange(T + 1))
    return np.maximum(cum[end] - cum, 0.0)


class DiTreeSST(DiTree):
    """DiTree's sampler on the SST backbone, anytime by default (see the module doc)."""

    name = "ditree-sst"
    config_class: ClassVar[type] = DiTreeSSTConfig

    def _resolve(self, cfg: DiTreeSSTConfig, robot: str) -> DiTreeSSTConfig:
        cfg = resolve_robot_defaults(cfg, "ditree-sst", robot)  # its own first, then DiTree's
        cfg = super()._resolve(cfg, robot)
        if cfg.selection_radius is None or cfg.pruning_radius is None:
            raise ValueError(f"no default ditree-sst radii for robot {robot!r}; set "
                             "selection_radius and pruning_radius")
        cfg = with_fallbacks(cfg)
        if cfg.follow_share > 0 and cfg.follow_lookahead_m is None:
            raise ValueError(f"no default follow_lookahead_m for robot {robot!r}; set it with "
                             "follow_share > 0")
        check_guided_follows(cfg)
        return cfg

    def _make_backbone(self, sampler, cfg: DiTreeSSTConfig, flow) -> DiTreeSSTBackbone:
        from .learning.sampler import FlowSampler, resolve_checkpoint
        policies = {"": flow.policy}

        def policy(name: str):
            if name not in policies:
                policies[name] = resolve_checkpoint(flow.robot, name, euler_steps=cfg.euler_steps)
            return policies[name]

        def like_flow(name: str, goal_bias: float) -> FlowSampler:   # the tree's edges, another policy
            return FlowSampler(policy=policy(name), robot=flow.robot, goal_bias=goal_bias,
                               execute_steps=flow.execute_steps, edge_steps=flow.edge_steps)

        shortcut = like_flow(cfg.shortcut_checkpoint, 0.0)   # the shortcuts choose their own targets
        sst = like_flow(cfg.sst_checkpoint, flow.goal_bias) if cfg.sst_checkpoint else None
        return DiTreeSSTBackbone(sampler, cfg, shortcut, sst)

    def plan(self, problem: PlanningProblem, budget_s: float, seed: int) -> PlanResult:
        result = super().plan(problem, budget_s, seed)
        backbone = self._backbone(problem.robot.name)
        result.extra.update(backbone.shortcut_stats, share_halvings=backbone.time_share.halvings)
        return result
