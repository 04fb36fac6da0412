"""Bad planner parameters fail at construction with a ValueError naming the parameter, and every
planner reads its budget the same way (planners.base.Deadline): 0, negative or NaN is an error,
a huge finite budget or inf plans until solved."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ditree_envs.car.robot import CAR
from ditree_envs.maze import Maze
from ditree_envs.problem import PlanningProblem
from planners import make_planner
from planners.checks import check_params
from planners.tree import BackboneConfig

OPEN = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 0, 0, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]


@pytest.fixture(scope="module")
def tiny() -> PlanningProblem:
    maze = Maze.load(OPEN, cell_size=1.0, name="tiny")
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world((1, 1)), 0.0),
                           maze.cell_to_world((3, 3)), CAR.goal_tolerance, name="tiny")


BAD = [
    ("rrt", {"goal_bias": 2}, r"goal_bias must be in \[0, 1\], got 2"),
    ("rrt", {"goal_bias": -1}, r"goal_bias must be in \[0, 1\], got -1"),
    ("rrt", {"goal_bias": "abc"}, r"goal_bias must be a number, got 'abc'"),
    ("rrt", {"goal_bias": math.nan}, r"goal_bias must be a finite number, got nan"),
    ("rrt", {"heading_weight": math.nan}, r"heading_weight must be a finite number, got nan"),
    ("rrt", {"heading_weight": -0.5}, r"heading_weight must be >= 0, got -0.5"),
    ("rrt", {"other_weight": math.inf}, r"other_weight must be a finite number, got inf"),
    ("rrt", {"min_steps": 2.5}, r"min_steps must be a whole number, got 2.5"),
    ("rrt", {"intermediate_states": "yes"}, r"intermediate_states must be true or false, got 'yes'"),
    ("rrt", {"state_space": "torus"}, r"state_space must be 'realvector' or 'compound'"),
    ("sst", {"goal_bias": 1.5}, r"goal_bias must be in \[0, 1\], got 1.5"),
    ("sst", {"selection_radius": -0.1}, r"selection_radius must be >= 0, got -0.1"),
    ("sst", {"pruning_radius": math.nan}, r"pruning_radius must be a finite number, got nan"),
    ("sst", {"pruning_radius": -1}, r"pruning_radius must be >= 0, got -1"),
    ("sst", {"batch_size": 0}, r"batch_size must be >= 1, got 0"),
    ("rrt-uniform", {"goal_bias": -0.1}, r"goal_bias must be in \[0, 1\], got -0.1"),
    ("rrt-uniform", {"heading_weight": math.nan}, r"heading_weight must be a finite number"),
    ("rrt-uniform", {"min_prefix_steps": 0}, r"min_prefix_steps must be >= 1, got 0"),
    ("rrt-uniform", {"max_failures": -1}, r"max_failures must be >= 0, got -1"),
    ("rrt-uniform", {"hold": 0}, r"hold must be >= 1, got 0"),
    ("rrt-uniform", {"horizon": True}, r"horizon must be a whole number, got True"),
    ("ditree", {"diffusion_goal_bias": 5}, r"diffusion_goal_bias must be in \[0, 1\], got 5"),
    ("ditree", {"goal_bias": 5}, r"goal_bias must be in \[0, 1\], got 5"),
    ("ditree", {"uniform_fraction": -0.5}, r"uniform_fraction must be in \[0, 1\], got -0.5"),
    ("ditree", {"euler_steps": 0}, r"euler_steps must be >= 1, got 0"),
    ("ditree", {"execute_steps": -8}, r"execute_steps must be >= 0, got -8"),
    ("ditree", {"max_failures": -1}, r"max_failures must be >= 0, got -1"),
    ("ditree", {"checkpoint": "/no/such.pt"}, r"checkpoint '/no/such.pt' is not a file"),
    ("dp", {"parallel_rollouts": 0}, r"parallel_rollouts must be >= 1, got 0"),
    ("dp", {"euler_steps": 1.5}, r"euler_steps must be a whole number, got 1.5"),
    ("dp", {"checkpoint": "/no/such.pt"}, r"checkpoint '/no/such.pt' is not a file"),
]


@pytest.mark.parametrize("name, params, msg", BAD)
def test_a_bad_parameter_fails_at_construction(name, params, msg):
    with pytest.raises(ValueError, match=msg):
        make_planner(name, **params)


def test_defaults_and_numpy_values_are_accepted():
    for name in ("rrt", "sst", "rrt-uniform"):
        make_planner(name)
    make_planner("rrt", goal_bias=np.float64(0.3), min_steps=np.int64(4), max_steps=8)
    make_planner("sst", selection_radius=0, pruning_radius=0.05)


def test_the_check_covers_backbone_subclasses():
    cfg = BackboneConfig(goal_bias=1.0)
    cfg.goal_bias = 3.0  # changed after construction: check_params still tells
    with pytest.raises(ValueError, match="goal_bias"):
        check_params(cfg, BackboneConfig.RANGES)


@pytest.mark.parametrize("name", ["rrt", "sst", "rrt-uniform"])
@pytest.mark.parametrize("budget", [0.0, -1.0, math.nan])
def test_a_budget_that_is_not_positive_is_an_error(tiny, name, budget):
    with pytest.raises(ValueError, match="budget must be > 0 seconds"):
        make_planner(name).plan(tiny, budget, 0)


@pytest.mark.parametrize("budget", [math.inf, 1e308, 1e10])
def test_rrt_plans_with_a_huge_budget(tiny, budget):
    pytest.importorskip("ompl")
    res = make_planner("rrt").plan(tiny, budget, 0)
    assert res.success and res.iterations > 0, res.extra
