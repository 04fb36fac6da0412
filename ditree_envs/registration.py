"""Registers every ditree environment id with Gymnasium (idempotent).

The ids come from the robot registry (:mod:`ditree_envs.robots`): each robot's spec names its env
classes, scenarios and time limit; :func:`~ditree_envs.robots.register_robot` registers a new
robot's ids itself.
"""

from __future__ import annotations

from .robots import get_robot, robot_names

CAR_MAX_STEPS = 3000  # 60 s of simulated time (the car spec's max_episode_steps)
ANT_MAX_STEPS = 1000  # 50 s of simulated time, gymnasium-robotics' AntMaze default


def env_ids(robot: str) -> list[str]:
    """All ids of a registered robot: per scenario, the training maze, the any-map env and the
    procedural env (a new generated map at each reset)."""
    return get_robot(robot).env_ids()


def car_env_ids() -> list[str]:
    """All registered CarMaze ids (:func:`env_ids` of the car)."""
    return env_ids("car")


def ant_env_ids() -> list[str]:
    """All registered AntMaze ids (:func:`env_ids` of the ant)."""
    return env_ids("ant")


def register_envs() -> None:
    """Register the ids of every robot in the registry (the ant's need MuJoCo only when made)."""
    for name in robot_names():
        get_robot(name).register_envs()
