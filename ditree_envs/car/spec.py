"""The car's entry in the robot registry (:mod:`ditree_envs.robots`).

Data only: importing this module imports neither the dynamics nor numba; the model, the envs and
the scalar OMPL hooks are ``"module:attr"`` strings resolved on first use.
"""

from __future__ import annotations

import numpy as np

from ..robots import ExpertSpec, RobotSpec, register_robot
from ..scenarios import TEST_ORDER, TRAIN_MAP, VALIDATION_ORDER

MAX_EPISODE_STEPS = 3000  # 60 s of simulated time


def policy_obs(states: np.ndarray) -> np.ndarray:
    """``(v, D, delta)``: the car's dynamic states, what its policy sees besides map and goal."""
    return np.asarray(states, dtype=np.float64)[..., 3:6]


#: Values of the planners' tunables left unset, for the car (tuned on its validation scenarios:
#: docs/planners.md).
PLANNER_DEFAULTS = {
    "rrt": {"min_steps": 8, "max_steps": 64},
    "sst": {"min_steps": 8, "max_steps": 64, "selection_radius": 0.2, "pruning_radius": 0.1},
    "ditree": {"edge_steps": 64, "execute_steps": 16, "keep_valid_prefix": False, "max_failures": 2,
               "batch_size": 16, "proposal": "adaptive"},
    "ditree-sst": {"selection_radius": 1.0, "pruning_radius": 0.1, "uniform_share": 1.0,
                   "shortcut_share": 0.25, "follow_share": 0.5, "follow_lookahead_m": 1.0,
                   "follow_clone": True, "optimise_share": 0.25},
    "dp": {"execute_steps": 8, "max_steps": 4000},
}

SPEC = register_robot(RobotSpec(
    name="car",
    robot="ditree_envs.car.robot:CAR",
    env_prefix="CarMaze",
    env_entry_point="ditree_envs.car.env:CarMazeEnv",
    procedural_entry_point="ditree_envs.car.env:ProceduralCarMazeEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    scenarios=tuple(TEST_ORDER + VALIDATION_ORDER),
    train_map=TRAIN_MAP,
    features=dict(state_dim=6, obs_dim=3, goal_scales=(4.0, 16.0), lateral_action=1, lateral_obs=2,
                  obs="ditree_envs.car.spec:policy_obs",
                  model=dict(horizon=64, action_dim=2, map_size=20),
                  execute_steps=8, val_max_steps=1000, mirror_p=0.5),
    footprint=((0.075, 0.10), (-0.075, 0.10)),  # = robot.DISC_OFFSET, DISC_RADIUS (test checks)
    scalar_hooks="ditree_envs.car.robot:scalar_hooks",
    planner_defaults=PLANNER_DEFAULTS,
    checkpoint="carmaze.pt",  # trained on generated maps + the training maze (docs/procedural.md)
    student_checkpoint="carmaze_onestep.pt",
    named_checkpoints={"flow-onemaze": "carmaze_onemaze.pt",  # trained on the training maze only
                       "student-onemaze": "carmaze_onemaze_onestep.pt"},
    dataset_id="ditree/carmaze-train-expert-v0",
    expert=ExpertSpec(help="expert CarMaze episodes (grid path + pure pursuit)",
                      run="ditree_envs.experts.cli:run_car", max_steps=1500),
))
