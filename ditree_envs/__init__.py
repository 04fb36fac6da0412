"""ditree_envs: Gymnasium planning environments (CarMaze, AntMaze) on the DiTree maps.

Importing the package registers every environment id, e.g. ``CarMaze-Warehouse1-v0``;
``gym.make("ditree_envs:CarMaze-Race-v0")`` imports and registers in one go.
"""

from __future__ import annotations

from .maze import MapError, Maze, builtin_map_names
from .problem import PlanningProblem, Robot
from .registration import ant_env_ids, car_env_ids, register_envs
from .scenarios import (
                        TEST_ORDER,
                        TRAIN_MAP,
                        VALIDATION_ORDER,
                        Scenario,
                        get_scenario,
                        read_scenario_file,
                        scenario_split,
                        scenarios,
)

__all__ = [
    "MapError", "Maze", "builtin_map_names", "PlanningProblem", "Robot", "Scenario", "get_scenario",
    "read_scenario_file", "scenario_split", "scenarios", "TEST_ORDER", "VALIDATION_ORDER",
    "TRAIN_MAP", "register_envs", "car_env_ids", "ant_env_ids",
]
__version__ = "0.1.0"

register_envs()
