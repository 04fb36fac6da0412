"""Registers every ditree environment id with Gymnasium (idempotent)."""

from __future__ import annotations

import gymnasium as gym

from .scenarios import TEST_ORDER, VALIDATION_ORDER

CAR_MAX_STEPS = 3000  # 60 s of simulated time
ANT_MAX_STEPS = 1000  # 50 s of simulated time, gymnasium-robotics' AntMaze default


def car_env_ids() -> list[str]:
    """All registered CarMaze ids: per scenario, the training maze, the any-map env and the
    procedural env (a new generated map at each reset)."""
    return [f"CarMaze-{n}-v0" for n in TEST_ORDER + VALIDATION_ORDER] + [
        "CarMaze-Train-v0", "CarMaze-v0", "CarMaze-Procedural-v0"]


def ant_env_ids() -> list[str]:
    """All registered AntMaze ids: per scenario, the training maze, the any-map env and the
    procedural env (a new generated map at each reset)."""
    return [f"AntMaze-{n}-v0" for n in TEST_ORDER + VALIDATION_ORDER] + [
        "AntMaze-Train-v0", "AntMaze-v0", "AntMaze-Procedural-v0"]


def _register(env_id: str, entry_point: str, max_steps: int, **kwargs) -> None:
    if env_id in gym.registry:
        return
    gym.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps, kwargs=kwargs)


def register_envs() -> None:
    """Register the CarMaze (and, where available, AntMaze) ids."""
    car = "ditree_envs.car.env:CarMazeEnv"
    for name in TEST_ORDER + VALIDATION_ORDER:
        _register(f"CarMaze-{name}-v0", car, CAR_MAX_STEPS, scenario=name)
    _register("CarMaze-Train-v0", car, CAR_MAX_STEPS, maze_map="D4RL_large")
    _register("CarMaze-v0", car, CAR_MAX_STEPS)
    _register("CarMaze-Procedural-v0", "ditree_envs.car.env:ProceduralCarMazeEnv", CAR_MAX_STEPS)
    ant = "ditree_envs.ant.env:AntMazeEnv"
    for name in TEST_ORDER + VALIDATION_ORDER:
        _register(f"AntMaze-{name}-v0", ant, ANT_MAX_STEPS, scenario=name)
    _register("AntMaze-Train-v0", ant, ANT_MAX_STEPS, maze_map="D4RL_large")
    _register("AntMaze-v0", ant, ANT_MAX_STEPS)
    _register("AntMaze-Procedural-v0", "ditree_envs.ant.env:ProceduralAntMazeEnv", ANT_MAX_STEPS)
