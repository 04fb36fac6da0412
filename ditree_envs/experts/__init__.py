"""Expert demonstrations for the learned sampler: generators, Minari datasets and statistics.

``ditree-dataset car --episodes N --seed S`` (see :mod:`ditree_envs.experts.cli`) writes expert
CarMaze episodes on the training maze as a Minari dataset.
"""

from __future__ import annotations

from .car_expert import CarEpisode, CarExpertConfig, GenerationReport, generate, plan_episode, rollout

__all__ = ["CarEpisode", "CarExpertConfig", "GenerationReport", "generate", "plan_episode", "rollout"]
