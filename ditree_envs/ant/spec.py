"""The ant's entry in the robot registry (:mod:`ditree_envs.robots`).

Data and numpy only: importing this module does not import MuJoCo or gymnasium-robotics; the
model and the envs are ``"module:attr"`` strings resolved on first use. The ant has no scalar
OMPL hooks (its step is a MuJoCo rollout), so OMPL planners call its batched ``propagate``.
"""

from __future__ import annotations

import numpy as np

from ..local_map import to_heading_frame
from ..robots import ExpertSpec, RobotSpec, register_robot
from ..scenarios import TEST_ORDER, TRAIN_MAP, VALIDATION_ORDER

MAX_EPISODE_STEPS = 1000  # 50 s of simulated time, gymnasium-robotics' AntMaze default


def quaternion_rot6d(q: np.ndarray) -> np.ndarray:
    """``q[..., 4]`` as (w, x, y, z) -> the first two columns of its rotation matrix, ``[..., 6]``
    (column-major: R00, R10, R20, R01, R11, R21). The quaternion need not be normalised."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
                     2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], axis=-1)


def policy_obs(states: np.ndarray) -> np.ndarray:
    """The ant's 29 policy features, all in the torso's yaw frame (planners/learning/features.py
    explains the choice): torso height, orientation relative to the yaw as rot6d, 8 hinge
    angles, the linear velocity turned into the yaw frame, the 11 other velocities."""
    s = np.asarray(states, dtype=np.float64)
    r = quaternion_rot6d(s[..., 3:7])  # columns x = r[0:3], y = r[3:6] of R
    yaw = np.arctan2(r[..., 1], r[..., 0])
    # Rz(-yaw) R, column by column, and the linear velocity in the yaw frame
    cols = [np.concatenate([to_heading_frame(r[..., k:k + 2], yaw), r[..., k + 2:k + 3]], axis=-1)
            for k in (0, 3)]
    v_yaw = to_heading_frame(s[..., 15:17], yaw)
    return np.concatenate([s[..., 2:3], cols[0], cols[1], s[..., 7:15], v_yaw, s[..., 17:29]], axis=-1)


#: Values of the planners' tunables left unset, for the ant: edge durations as measured on the ant
#: by the AntMaze issue (uniform torques held 2-20 steps of 0.05 s), SST's radii the car's scaled
#: by the 4 m cells, DiTree's chosen on the ant's validation scenarios (docs/planners.md; its map
#: heuristic, guide_pool and guide_lookahead_m, on those and a generated validation split:
#: docs/speed.md, section 7; ditree-sst inherits it, docs/anytime.md), ditree-sst's shares and
#: following (half of it along the map heuristic's route, half of its rows started where the
#: path is slow, each batch a beam of clones) on them too (docs/anytime.md), DP's the paper's.
PLANNER_DEFAULTS = {
    "rrt": {"min_steps": 2, "max_steps": 20},
    "sst": {"min_steps": 2, "max_steps": 20, "selection_radius": 0.8, "pruning_radius": 0.4},
    "ditree": {"edge_steps": 32, "execute_steps": 4, "keep_valid_prefix": True, "max_failures": 0,
               "batch_size": 8, "proposal": "policy", "guide_pool": 16, "guide_lookahead_m": 8.0},
    "ditree-sst": {"selection_radius": 0.8, "pruning_radius": 0.4, "uniform_share": 0.0,
                   "shortcut_share": 0.5, "follow_share": 1.0, "follow_lookahead_m": 12.0,
                   "follow_guide_share": 0.5, "follow_waste_share": 0.5, "follow_clone": True},
    "dp": {"execute_steps": 2, "max_steps": 1000},
}

SPEC = register_robot(RobotSpec(
    name="ant",
    robot="ditree_envs.ant.robot:ANT",
    env_prefix="AntMaze",
    env_entry_point="ditree_envs.ant.env:AntMazeEnv",
    procedural_entry_point="ditree_envs.ant.env:ProceduralAntMazeEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
    scenarios=tuple(TEST_ORDER + VALIDATION_ORDER),
    train_map=TRAIN_MAP,
    extra="ant",
    features=dict(state_dim=29, obs_dim=29, goal_scales=(8.0, 32.0), lateral_action=-1, lateral_obs=-1,
                  obs="ditree_envs.ant.spec:policy_obs",
                  model=dict(horizon=16, action_dim=8, map_size=16, widths=(64, 128, 256)),
                  execute_steps=2, val_max_steps=1000, mirror_p=0.0, yaw_frame=True),
    footprint=((0.0, 1.2),),  # = robot.TORSO_RADIUS (test checks)
    planner_defaults=PLANNER_DEFAULTS,
    checkpoint="antmaze.pt",  # trained on the training maze only (docs/learning.md)
    student_checkpoint="antmaze_onestep.pt",  # its one-step student, the default (docs/speed.md, 5)
    dataset_id="ditree/antmaze-train-expert-v0",
    expert=ExpertSpec(help="expert AntMaze episodes (cell-path waypoints + CPG trot gait)",
                      run="ditree_envs.experts.cli:run_ant", max_steps=1000,
                      add_arguments="ditree_envs.experts.cli:add_ant_arguments"),
))
