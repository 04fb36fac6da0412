"""rrt-uniform: the project's kinodynamic RRT backbone with uniformly random actions.

DiTree is this same backbone (:class:`planners.tree.RRTBackbone`) with the learned sampler in place
of :class:`planners.samplers.UniformSampler`, so the two differ only in where actions come from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ditree_envs.problem import PlanningProblem

from .base import PlanResult, param
from .checks import Ranges
from .samplers import UniformSampler
from .tree import BackboneConfig, RRTBackbone


@dataclass
class UniformRRTConfig(BackboneConfig):
    """Backbone tunables plus the uniform sampler's."""

    horizon: int = param(64, "edge length in env steps (64 = 1.28 s, DiTree's edge length)")
    hold: int = param(8, "env steps each random action is held (1 = new action every step; "
                         "64 = one action per edge; 8 explored best on validation)")
    min_steps: int = param(0, "if > 0, draw each edge's length uniformly in min_steps..horizon "
                              "(OMPL-style random durations); 0 = fixed horizon")

    RANGES: ClassVar[Ranges] = {**BackboneConfig.RANGES, "horizon": (1, None), "hold": (1, None),
                                "min_steps": (0, None)}


class UniformRRT:
    """RRT backbone + uniform action sampler."""

    name = "rrt-uniform"

    def __init__(self, **params):
        self.cfg = UniformRRTConfig(**params)
        c = self.cfg
        sampler = UniformSampler(c.horizon, c.hold, c.min_steps or None)
        self.backbone = RRTBackbone(sampler, c,
                                    implementation="ditree RRT backbone + uniform sampler (numpy)")

    def plan(self, problem: PlanningProblem, budget_s: float, seed: int) -> PlanResult:
        return self.backbone.run(problem, budget_s, seed)
