"""The point's entry in the robot registry (:mod:`ditree_envs.robots`).

Data and numpy only: importing this module imports neither MuJoCo nor numba; the model, the envs
and the OMPL hooks are ``"module:attr"`` strings resolved on first use. The point plans on the
car's scenario tables (the same maps and 1 m cells; the start heading is ignored).
"""

from __future__ import annotations

import numpy as np

from ..robots import ExpertSpec, RobotSpec, register_robot
from ..scenarios import TEST_ORDER, TRAIN_MAP, VALIDATION_ORDER

MAX_EPISODE_STEPS = 3000  # 30 s of simulated time at 0.01 s per step


def policy_obs(states: np.ndarray) -> np.ndarray:
    """``(vx, vy)``: the ball's velocity, what its policy sees besides map and goal."""
    return np.asarray(states, dtype=np.float64)[..., 2:4]


#: Values of the planners' tunables left unset, for the point (docs/robots.md says how each was
#: chosen on the validation scenarios).
PLANNER_DEFAULTS = {
    "rrt": {"min_steps": 5, "max_steps": 25},
    "sst": {"min_steps": 10, "max_steps": 50, "selection_radius": 1.0, "pruning_radius": 0.1},
    "ditree": {"edge_steps": 64, "execute_steps": 16, "keep_valid_prefix": False, "max_failures": 2,
               "batch_size": 16, "proposal": "policy"},
    "ditree-sst": {"selection_radius": 0.5, "pruning_radius": 0.1, "follow_share": 0.0,
                   "follow_lookahead_m": 1.0},
    "dp": {"execute_steps": 8, "max_steps": 3000},
}

SPEC = register_robot(RobotSpec(
    name="point",
    robot="ditree_envs.point.robot:POINT",
    env_prefix="PointMaze",
    env_entry_point="ditree_envs.point.env:PointMazeEnv",
    procedural_entry_point="ditree_envs.point.env:ProceduralPointMazeEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    scenarios=tuple(TEST_ORDER + VALIDATION_ORDER),
    train_map=TRAIN_MAP,
    scenario_tables="car",
    extra="point",
    features=dict(state_dim=4, obs_dim=2, goal_scales=(2.5, 16.0), lateral_action=-1, lateral_obs=-1,
                  obs="ditree_envs.point.spec:policy_obs",
                  model=dict(horizon=32, action_dim=2, map_size=20),
                  execute_steps=8, val_max_steps=3000, mirror_p=0.0),
    footprint=((0.0, 0.102),),  # = robot.COLLISION_RADIUS: ball + MuJoCo's contact margin (test checks)
    scalar_hooks="ditree_envs.point.robot:scalar_hooks",
    planner_defaults=PLANNER_DEFAULTS,
    checkpoint="pointmaze.pt",
    dataset_id="ditree/pointmaze-train-expert-v0",
    expert=ExpertSpec(help="expert PointMaze episodes (grid path + velocity tracking)",
                      run="ditree_envs.experts.cli:run_point", max_steps=3000),
))
