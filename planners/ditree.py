"""DiTree: the kinodynamic RRT backbone with the flow-matching policy as its action sampler.

The backbone is :class:`planners.tree.RRTBackbone` (the same one ``rrt-uniform`` runs); only the
source of actions differs. Each expansion asks the policy, conditioned on the node's local map,
``(v, D, delta)``, previous action and a target (the goal with probability ``diffusion_goal_bias``,
otherwise the tree's random target), for a 64-step edge built closed-loop ``execute_steps`` actions
at a time with a fresh local map per chunk. Every state of the edge is checked for collision, so
returned paths are collision-free and dynamically feasible whatever the policy proposes.

Tunables left at 0 (None for ``keep_valid_prefix`` and ``max_failures``, "" for ``proposal``)
take the robot's default (its ``planner_defaults["ditree"]`` in the robot registry,
:mod:`ditree_envs.robots`): the car expands 16 nodes per iteration, executes 16 actions per
policy call on 64-step edges, drops colliding edges, retires a node after 2 of them and uses the
adaptive proposal; the ant expands 8, executes 4 of its 16-action chunks on 32-step edges, keeps
the valid prefix of a colliding edge (chosen on the ant's validation scenarios by how fast the
tree grows: docs/planners.md), never retires a node, asks the policy for every row, and follows
the map heuristic (``guide_pool`` 16, ``guide_lookahead_m`` 8: its goal-biased expansions grow
from the nodes nearest the goal along the maze, and the policy aims at a point 8 m along the
maze's shortest path instead of at the goal; :mod:`planners.guide`, docs/speed.md section 7).
The results record the resolved values.

Loading the policy (once per planner object: about 0.1 s from the checkpoint's exported graph,
with no torch import; a few seconds when it must fall back to torch) happens in :meth:`prepare`
or at the first ``plan``, before the budget's clock starts, as a deployed planner loads its network
once; ``PlanResult.extra["policy_load_s"]`` records it, and the harness counts it in the cold
time (``cold_time_to_solution_s``).

Beyond the paper's code (measured on validation queries only: docs/planners.md, docs/speed.md):

* several expansions share one batched policy call (``batch_size``), and 16 actions are executed
  per policy call instead of 8 (half the network calls);
* on the car a node is retired from selection after 2 dropped expansions (``max_failures``): the
  nearest-node rule keeps choosing frontier nodes that face a wall;
* the car plans by default with the shipped one-step student of its flow policy
  (``carmaze_onestep.pt``, :mod:`planners.learning.distill`), about 30 times cheaper per chunk
  (``checkpoint="flow"`` plans with the flow model);
* the car's ``proposal`` is ``"adaptive"`` (:class:`~planners.samplers.AdaptiveSampler`): per
  2 m region a bandit sends a row to uniform actions (held 32 steps, ramped over 16 from the
  previous action so the path stays smooth) where uniform edges are kept clearly more often than
  the policy's, e.g. on open floors with boxes unlike the training corridors.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import ClassVar

from ditree_envs.problem import PlanningProblem

from .base import PlanResult, param, resolve_robot_defaults
from .checks import Ranges, check_file, policy_names
from .samplers import AdaptiveSampler, MixtureSampler, UniformSampler
from .tree import BackboneConfig, RRTBackbone


@dataclass
class DiTreeConfig(BackboneConfig):
    """Backbone tunables plus the learned sampler's."""

    batch_size: int = param(0, "expansions per iteration, one batched policy call per chunk; 0: the "
                               "robot's default (car 16, ant 8)")
    diffusion_goal_bias: float = param(0.85, "probability that an edge's policy target is the true "
                                             "goal rather than the tree's random target (paper: 0.85)")
    keep_valid_prefix: bool | None = param(None, "on a collision keep the edge up to the last valid "
                                                 "state; None: the robot's default (car no, ant yes)")
    max_failures: int | None = param(None, "retire a node from selection after this many dropped "
                                           "expansions (0 = never); None: the robot's default "
                                           "(car 2, ant never)")
    edge_steps: int = param(0, "env steps per edge; 0: the robot's default, car 64 (the paper's, "
                               "1.28 s), ant 32 (1.6 s; the paper: 64)")
    execute_steps: int = param(0, "actions executed per policy call before re-planning from the new "
                                  "state with a fresh local map; 0: the robot's default (car 16, "
                                  "measured faster than the paper's 8; ant 4, the paper: 2)")
    euler_steps: int = param(1, "flow-matching Euler steps per policy call (paper: 1)")
    uniform_fraction: float = param(0.0, "share of expansions that use uniform random actions "
                                         "(held 8 steps) instead of the policy")
    checkpoint: str = param("", "policy checkpoint path, or 'flow' / 'student' for a shipped one "
                                "(the car also ships 'flow-onemaze' / 'student-onemaze'); "
                                "empty = the robot's default (its shipped one-step student where "
                                "one ships, else its flow policy)")
    proposal: str = param("", "where expansions get their actions: 'policy' (every row; "
                              "uniform_fraction mixes in a fixed share of uniform rows) or "
                              "'adaptive' (per region, a bandit between the policy and uniform "
                              "actions on how often each one's edges are kept); empty: the robot's "
                              "default (car adaptive, ant policy)")
    guide_pool: int | None = param(None, "goal-biased expansions grow from one of the this-many "
                                         "nodes with the shortest grid path to the goal "
                                         "(planners/guide.py); 0 = the node nearest the goal (the "
                                         "paper's); None: the robot's default")
    guide_lookahead_m: float | None = param(None, "the policy's goal rows aim at the point this far "
                                                  "along the grid's shortest path to the goal [m]; "
                                                  "0 = at the goal (the paper's); None: the robot's "
                                                  "default")
    adaptive_region_m: float = param(2.0, "side of an adaptive proposal's regions [m]")
    adaptive_bonus: float = param(0.15, "how much more often uniform edges must be kept in a region "
                                        "before the adaptive proposal prefers them to the policy")
    adaptive_hold: int = param(32, "env steps each uniform action of the adaptive proposal is held")
    adaptive_ramp: int = param(16, "steps over which the adaptive proposal's uniform actions ramp "
                                   "from the previous action (0 = jump)")

    RANGES: ClassVar[Ranges] = {**BackboneConfig.RANGES, "diffusion_goal_bias": (0.0, 1.0),
                                "uniform_fraction": (0.0, 1.0), "edge_steps": (0, None),
                                "execute_steps": (0, None), "euler_steps": (1, None), "batch_size": (0, None),
                                "adaptive_region_m": (1e-3, None), "adaptive_bonus": (-1.0, 1.0),
                                "adaptive_hold": (1, None), "adaptive_ramp": (0, None)}
    PROPOSALS: ClassVar[tuple[str, ...]] = ("policy", "adaptive")

    def __post_init__(self) -> None:
        super().__post_init__()
        check_file(self, "checkpoint", policy_names())
        if self.proposal and self.proposal not in self.PROPOSALS:
            raise ValueError(f"proposal must be one of {', '.join(self.PROPOSALS)}, got {self.proposal!r}")
        if self.adaptive_ramp > self.adaptive_hold:
            raise ValueError(f"adaptive_ramp ({self.adaptive_ramp}) must not exceed adaptive_hold "
                             f"({self.adaptive_hold})")
        if self.proposal == "adaptive" and self.uniform_fraction > 0:
            raise ValueError("proposal='adaptive' chooses the uniform share itself; leave "
                             "uniform_fraction at 0")


class DiTree:
    """RRT backbone + :class:`planners.learning.sampler.FlowSampler`."""

    name = "ditree"
    config_class: ClassVar[type] = DiTreeConfig

    def __init__(self, **params):
        self.cfg = self.config_class(**params)
        self._backbones: dict[str, RRTBackbone] = {}
        self._load_s: dict[str, float] = {}
        self._policies: dict[str, object] = {}

    def policy(self, robot: str):
        """The :class:`~planners.learning.policy.FlowPolicy` this planner samples with for
        ``robot`` (loaded on first use)."""
        self._backbone(robot)
        return self._policies[robot]

    def _backbone(self, robot: str) -> RRTBackbone:
        if robot not in self._backbones:
            t0 = time.perf_counter()
            from .learning.sampler import FlowSampler  # torch only when DiTree is used
            c = self.cfg
            if not c.proposal and c.uniform_fraction > 0:
                c = replace(c, proposal="policy")  # a fixed uniform share asks for the mixture
            c = self._resolve(c, robot)
            if not c.proposal:
                c = replace(c, proposal="policy")  # a robot without defaults
            if not c.batch_size:
                c = replace(c, batch_size=8)
            c = replace(c, guide_pool=c.guide_pool or 0, guide_lookahead_m=c.guide_lookahead_m or 0.0)
            flow = sampler = FlowSampler(checkpoint=c.checkpoint or None, robot=robot,
                                         goal_bias=c.diffusion_goal_bias, execute_steps=c.execute_steps,
                                         edge_steps=c.edge_steps, euler_steps=c.euler_steps)
            self._policies[robot] = flow.policy
            if c.proposal == "adaptive":
                uniform = UniformSampler(c.edge_steps, hold=c.adaptive_hold, ramp=c.adaptive_ramp)
                sampler = AdaptiveSampler(sampler, uniform,
                                          region_m=c.adaptive_region_m, policy_bonus=c.adaptive_bonus)
            elif c.uniform_fraction > 0:
                uniform = UniformSampler(c.edge_steps, hold=8)
                sampler = MixtureSampler(sampler, uniform, c.uniform_fraction)
            self._backbones[robot] = self._make_backbone(sampler, c, flow)
            self._load_s[robot] = time.perf_counter() - t0
        return self._backbones[robot]

    def _resolve(self, cfg: DiTreeConfig, robot: str) -> DiTreeConfig:
        """``cfg`` with the robot's defaults for the unset tunables (a subclass adds its own)."""
        return resolve_robot_defaults(cfg, "ditree", robot)

    def _make_backbone(self, sampler, cfg: DiTreeConfig, flow) -> RRTBackbone:
        """The search that runs with the tree's ``sampler`` (``flow``, the loaded policy's
        sampler, alone or inside an adaptive or mixture sampler): DiTree's is the RRT backbone."""
        return RRTBackbone(sampler, cfg, implementation="ditree RRT + flow policy")

    def prepare(self, problem: PlanningProblem) -> None:
        """Load the policy for this problem's robot (once per planner object)."""
        self._backbone(problem.robot.name)

    def plan(self, problem: PlanningProblem, budget_s: float, seed: int) -> PlanResult:
        """Plan; the one-off policy load (in :meth:`prepare`, or here on the first call) happens
        before the budget starts and is reported in ``extra["policy_load_s"]``."""
        backbone = self._backbone(problem.robot.name)
        result = backbone.run(problem, budget_s, seed)
        if isinstance(backbone.sampler, AdaptiveSampler):
            result.extra["policy_rows"], result.extra["uniform_rows"] = map(int, backbone.sampler.arm_counts)
        result.extra["policy_load_s"] = self._load_s[problem.robot.name]
        result.extra["policy_backend"] = self._policies[problem.robot.name].backend
        return result
