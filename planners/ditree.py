"""DiTree: the kinodynamic RRT backbone with the flow-matching policy as its action sampler.

The backbone is :class:`planners.tree.RRTBackbone` (the same one ``rrt-uniform`` runs); only the
source of actions differs. Each expansion asks the policy, conditioned on the node's local map,
``(v, D, delta)``, previous action and a target (the goal with probability ``diffusion_goal_bias``,
otherwise the tree's random target), for a 64-step edge built closed-loop 8 actions at a time with a
fresh local map per chunk. Every state of the edge is checked for collision, so returned paths are
collision-free and dynamically feasible whatever the policy proposes.

Beyond the paper's code (measured on the validation scenarios, docs/planners.md): several
expansions share one batched policy call (``batch_size``), and an edge that collides keeps its
valid prefix (``keep_valid_prefix``), which turns a policy's near-miss into tree growth instead of
waste.
"""

from __future__ import annotations

from dataclasses import dataclass

from ditree_envs.problem import PlanningProblem

from .base import PlanResult, param
from .tree import BackboneConfig, RRTBackbone


@dataclass
class DiTreeConfig(BackboneConfig):
    """Backbone tunables plus the learned sampler's."""

    diffusion_goal_bias: float = param(0.85, "probability that an edge's policy target is the true "
                                             "goal rather than the tree's random target (paper: 0.85)")
    edge_steps: int = param(64, "env steps per edge (paper: 64 = 1.28 s)")
    execute_steps: int = param(8, "actions executed per policy call before re-planning from the "
                                  "new state with a fresh local map (paper: 8)")
    euler_steps: int = param(1, "flow-matching Euler steps per policy call (paper: 1)")
    checkpoint: str = param("", "policy checkpoint path; empty = the one shipped in the package")


class DiTree:
    """RRT backbone + :class:`planners.learning.sampler.FlowSampler`."""

    name = "ditree"

    def __init__(self, **params):
        params.setdefault("batch_size", 8)
        params.setdefault("keep_valid_prefix", True)
        self.cfg = DiTreeConfig(**params)
        self._backbones: dict[str, RRTBackbone] = {}

    def _backbone(self, robot: str) -> RRTBackbone:
        if robot not in self._backbones:
            from .learning.sampler import FlowSampler  # torch only when DiTree is used
            c = self.cfg
            sampler = FlowSampler(checkpoint=c.checkpoint or None, robot=robot,
                                  goal_bias=c.diffusion_goal_bias, execute_steps=c.execute_steps,
                                  edge_steps=c.edge_steps, euler_steps=c.euler_steps)
            self._backbones[robot] = RRTBackbone(sampler, c, implementation="ditree RRT + flow policy")
        return self._backbones[robot]

    def plan(self, problem: PlanningProblem, budget_s: float, seed: int) -> PlanResult:
        return self._backbone(problem.robot.name).run(problem, budget_s, seed)
