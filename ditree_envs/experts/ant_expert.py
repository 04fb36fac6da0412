"""The ant expert: a CPG trot gait with joint PD tracking, steered along a cell path of the maze.

Three layers, all batched over episodes that advance in lock-step:

1. **Waypoints** (:class:`WaypointFollower`, the way D4RL and Minari drove their ants). A shortest
   4-connected cell path from the start cell to the goal cell, descending the BFS distance field
   of :meth:`Maze.cell_distances` with per-episode random tie-breaking (so equally short routes
   differ between episodes). Each path cell after the start becomes a waypoint at its centre plus
   uniform noise of +-``waypoint_noise`` m per axis; the last waypoint is the exact goal. The
   follower has memory: it advances when the torso comes within ``switch_radius`` of the current
   waypoint, never aims behind the path cell the torso is in, and replans from the current cell
   if noise pushes the ant off the path.
2. **Steering** (:meth:`CPGController.steer`). The travel direction aims at a carrot
   ``lookahead`` metres along the segment from the previous waypoint to the current one, past the
   torso's projection on it (so the ant keeps to the corridor's centre line instead of cutting
   toward the waypoint from wherever noise put it), bent against the torso's velocity across that
   direction (``drift_gain``, which damps the sideways momentum a corner leaves), and pushed away
   from walls along the gradient of the torso disc's clearance once it drops below
   ``wall_margin`` (``wall_gain``). It is then low-pass filtered in the world frame
   (``smoothing`` per step) and rotated into the torso's yaw frame as ``d``.
3. **Gait** (:class:`CPGController`). One phase ``phi`` runs at ``freq``; legs 1 and 3 (a diagonal
   pair) use ``phi``, legs 2 and 4 ``phi + pair_phase`` (a trot near pi). With ``t_i`` / ``r_i``
   leg i's tangential (counter-clockwise) and radial unit vectors (legs at 45, 135, 225, 315 deg)
   and ``w`` the torso's yaw rate, the joint targets are

   * hip_i  = a · hip_amp · clip(d·t_i − turn_gain · w, −1.5, 1.5) · cos(psi_i + delta)
   * ankle_i = s_i · clip(ank0 − a · lift · max(0, −sin psi_i) + a · radial_gain · (d·r_i) · sin psi_i,
     30 deg, 70 deg), with s_i the side's sign

   so the stance stroke of every leg pushes along ``d`` (the body is 4-fold symmetric, so the gait
   is omnidirectional and never needs to turn), the swing half-cycle lifts the foot, and the yaw
   term damps spinning. The amplitude ``a`` is the product of a tilt reflex,
   ``sqrt(clip((u_z − tilt_low) / (1 − tilt_low), 0, 1))`` with ``u_z`` the world-z component of the
   torso's up axis (a tilting ant stops pushing and stands on its ankles), and an arrival ramp
   ``clip(dist / arrive_radius, arrive_min, 1)`` toward the final goal. A PD law turns targets into
   torques, ``clip(kp (q* − q) − kd q', −1, 1)``, in the actuators' order.

The sixteen parameters (:class:`GaitParams`) were tuned by CMA-ES on maze episodes
(``benchmarks/tune_ant_expert.py``; the two wall-term ones picked by evaluation) and ship in
``ditree_envs/assets/ant_expert_params.json``; docs/ant_expert.md has the figures.

Action noise ("diverse", as D4RL and Minari): Gaussian ``N(0, action_noise^2)`` added to the PD
torques, then clipped to [-1, 1]; the stored actions are the noisy ones actually executed, rounded
to float32 (the env's action dtype) before simulation, so they replay bit for bit.

Simulation: one private MuJoCo ``MjData`` per episode on the open-floor ant model of
:class:`~ditree_envs.ant.robot.AntRobot`, stepped five MuJoCo steps per action (the model's solver
warm start is off, :func:`~ditree_envs.ant.robot.configure_model`), so an episode's states
equal ``ANT.propagate(start, actions)`` exactly (and ``AntMazeEnv.step`` after ``reset``,
until a wall would be touched, which the 1.2 m disc test forbids). Each step the project's own
test (:meth:`AntRobot.in_collision`: torso disc against the grid, flipped, or not finite) ends
the episode, as does reaching the goal within
``success_radius`` (0.5 m by default, the paper's truncation radius for training data, tighter
than the planner's 1.8 m, so the data shows the ant arriving, slowing down on the arrival ramp).

The code: :mod:`~ditree_envs.experts.ant_gait` (the gait and its parameters),
:mod:`~ditree_envs.experts.ant_rollout` (waypoints, the follower, episodes, rollouts and their
counts) and :mod:`~ditree_envs.experts.ant_dataset` (Minari episodes, statistics and the dataset
writer); this module re-exports their public names.
"""

from __future__ import annotations

from .ant_dataset import (
    CHUNK,
    AntDatasetStats,
    ant_episode_buffer,
    ant_episode_metadata,
    generate_ant_dataset,
)
from .ant_gait import PARAMS_FILE, CPGController, GaitParams
from .ant_rollout import (
    OUTCOMES,
    AntEpisode,
    AntExpertConfig,
    AntReport,
    EpisodePlan,
    WaypointFollower,
    cell_path,
    episode_seed,
    evaluate,
    generate,
    plan_episode,
    rollout,
    waypoints_from_path,
)
from .dataset import DEFAULT_ANT_DATASET_ID

__all__ = [
    "CHUNK", "DEFAULT_ANT_DATASET_ID", "OUTCOMES", "PARAMS_FILE", "AntDatasetStats", "AntEpisode",
    "AntExpertConfig", "AntReport", "CPGController", "EpisodePlan", "GaitParams", "WaypointFollower",
    "ant_episode_buffer", "ant_episode_metadata", "cell_path", "episode_seed", "evaluate", "generate",
    "generate_ant_dataset", "plan_episode", "rollout", "waypoints_from_path",
]
