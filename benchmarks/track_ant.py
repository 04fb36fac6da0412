"""Executing a planned ant path in the maze world (walls as MuJoCo geoms), perturbed.

The world is the validator's (:func:`benchmarks.validate.maze_world`): the env's MuJoCo model of
the maze, the walls as boxes, every MuJoCo step checked for an ant-wall contact. A perturbed
world is the same model with other numbers: every geom's sliding friction times one factor, and
every ant body's mass and inertia times another, each drawn uniformly from ``[1 - a, 1 + a]``.
Execution stops at the first wall contact (a collision) or when the ant flips over.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ditree_envs.perturbation import Magnitudes
from ditree_envs.problem import PlanningProblem

from .track_car import Execution, path_deviation

CONTROLLERS = ("open-loop", "replan")


@dataclass(frozen=True)
class AntPerturbation(Magnitudes):
    """Relative magnitudes (0.2 = +-20 %) of the ant's perturbations."""

    friction: float = 0.2
    mass: float = 0.2

    ROBOT: ClassVar[str] = "ant"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and 0 <= v < 1):
                raise ValueError(f"ant perturbation {f.name} must be in [0, 1), got {v!r}")

    def factors(self, seed: int) -> dict[str, float]:
        return self.draw_factors(np.random.default_rng([int(seed), 16]), self.keys())


class AntWorld:
    """A (perturbed) maze world to execute ant actions in, from any state."""

    def __init__(self, problem: PlanningProblem, factors: dict[str, float] | None = None):
        from ditree_envs.ant.robot import AntRobot

        from .validate import maze_world

        self.problem = problem
        self.factors = dict(factors or {})
        model = None
        if any(f != 1.0 for f in self.factors.values()):
            model = AntRobot(problem.maze).model  # a fresh copy of the env's maze world
            model.geom_friction[:, 0] *= self.factors.get("friction", 1.0)
            torso = model.body("torso").id
            ant = np.flatnonzero(model.body_rootid == torso)
            model.body_mass[ant] *= self.factors.get("mass", 1.0)
            model.body_inertia[ant] *= self.factors.get("mass", 1.0)
        self.world = maze_world(problem.maze, model)

    def run(self, start: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, bool]:
        """``(states[k+1, 29], collided)``: the actions executed from ``start`` up to the first
        wall contact or flip."""
        from .validate import replay_ant_in_maze_world

        replay = replay_ant_in_maze_world(self.problem, actions, world=self.world, start=start)
        states = replay.states
        flipped = self.problem.robot.flipped(states)
        if flipped.any():
            return states[: int(np.argmax(flipped)) + 1], True
        return states, replay.contact_step is not None


def summarise(problem: PlanningProblem, planned: np.ndarray, states: np.ndarray, collided: bool,
              extra: dict | None = None) -> Execution:
    """An :class:`Execution` from executed states: cut at the first goal state."""
    reached_mask = problem.goal_reached(states)
    reached = bool(reached_mask.any())
    if reached:
        states = states[: int(np.argmax(reached_mask)) + 1]
        collided = False
    dev = path_deviation(problem.robot.position(planned), problem.robot.position(states))
    first = (len(states) - 1) * problem.dt if collided else float("nan")
    return Execution(states, reached, collided, first, dev, problem.dt, extra or {})


def execute_open_loop(problem: PlanningProblem, states: np.ndarray, actions: np.ndarray,
                      world: AntWorld) -> Execution:
    executed, collided = world.run(problem.start, actions)
    return summarise(problem, states, executed, collided)
