"""The robot registry is the one door: planners learn about robots only through it."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ditree_envs.robots import RobotSpec, UnknownRobotError, get_robot, register_robot, robot_names
from planners.base import resolve_robot_defaults

PLANNERS = Path(__file__).resolve().parents[2] / "planners"
ROBOT_PACKAGES = ("ditree_envs.car", "ditree_envs.ant", "ditree_envs.point")


def _imported_modules(path: Path, root: Path = PLANNERS.parent) -> list[str]:
    """Every module a file imports, at any depth (function-local imports included); relative
    imports resolved against the file's package."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            out.append(module)
            out += [f"{module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
            out.append(str(node.args[0].value))
    return out


def test_no_planner_module_imports_a_robot_package():
    files = sorted(PLANNERS.rglob("*.py"))
    assert len(files) > 10
    offenders = [f"{f.relative_to(PLANNERS.parent)}: {m}" for f in files for m in _imported_modules(f)
                 if any(m == p or m.startswith(p + ".") for p in ROBOT_PACKAGES)]
    assert not offenders, "planners must ask ditree_envs.robots, not import a robot:\n" + "\n".join(offenders)


def test_the_walker_sees_function_local_and_relative_imports(tmp_path):
    """The check above would catch the import it was written against (ompl_rrt's old one)."""
    probe = tmp_path / "planners" / "probe.py"
    probe.parent.mkdir()
    probe.write_text("def f():\n    from ditree_envs.car import dynamics\n    from .base import param\n")
    mods = _imported_modules(probe, tmp_path)
    assert "ditree_envs.car" in mods and "planners.base.param" in mods


def test_builtin_robots_and_unknown_names():
    assert robot_names()[:2] == ["car", "ant"]
    with pytest.raises(UnknownRobotError, match="unknown robot 'rover'; registered robots: car, ant"):
        get_robot("rover")
    with pytest.raises(ValueError, match="registered robots"):  # a ValueError too
        get_robot("rover")


def test_asking_about_the_ant_does_not_import_mujoco():
    code = ("import sys; from ditree_envs.robots import get_robot; s = get_robot('ant');"
            "s.env_ids(); s.defaults_for('sst'); from planners.learning.features import robot_features;"
            "robot_features('ant').cond_dim; print('mujoco' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_specs_agree_with_the_robot_models():
    from ditree_envs.car import robot as car

    spec = get_robot("car")
    assert spec.make_robot() is car.CAR and spec.make_robot().name == "car"
    assert spec.footprint == ((car.DISC_OFFSET, car.DISC_RADIUS), (-car.DISC_OFFSET, car.DISC_RADIUS))
    assert spec.features["state_dim"] == car.CAR.state_dim
    assert spec.features["model"]["action_dim"] == car.CAR.action_dim
    assert spec.features["model"]["map_size"] == car.CAR.local_map_size
    assert spec.env_ids()[-3:] == ["CarMaze-Train-v0", "CarMaze-v0", "CarMaze-Procedural-v0"]
    ant = get_robot("ant")
    assert ant.env_id("Race") == "AntMaze-Race-v0" and ant.extra == "ant"
    assert ant.features["state_dim"] == 29 and ant.footprint == ((0.0, 1.2),)


def test_ant_spec_footprint_matches_the_ant_model():
    pytest.importorskip("mujoco")
    from ditree_envs.ant.robot import ANT, TORSO_RADIUS

    assert get_robot("ant").make_robot() is ANT
    assert get_robot("ant").footprint == ((0.0, TORSO_RADIUS),)


def test_planner_defaults_come_from_the_spec():
    from planners.ditree import DiTreeConfig
    from planners.dp import DPConfig
    from planners.ompl_rrt import OMPLRRTConfig
    from planners.sst import SSTConfig

    assert resolve_robot_defaults(DPConfig(), "dp", "ant").max_steps == 1000
    assert resolve_robot_defaults(DiTreeConfig(), "ditree", "car").execute_steps == 16
    assert resolve_robot_defaults(SSTConfig(), "sst", "ant").selection_radius == 0.8
    # an unregistered robot, or a registered one without an entry, takes the car's
    assert resolve_robot_defaults(OMPLRRTConfig(), "rrt", "unregistered").max_steps == 64


@pytest.fixture
def third_robot():
    """A third robot registered through the registry alone: the car's model under another name,
    with its own planner defaults and env ids."""
    import gymnasium as gym

    from ditree_envs.car.robot import CarRobot

    class Rover(CarRobot):
        name = "rover"

    spec = register_robot(RobotSpec(
        name="rover", robot=Rover, env_prefix="RoverMaze", env_entry_point="ditree_envs.car.env:CarMazeEnv",
        scenarios=("Race",), max_episode_steps=50,
        scalar_hooks="ditree_envs.car.robot:scalar_hooks",
        planner_defaults={"rrt": {"min_steps": 4, "max_steps": 8}}))
    yield spec
    from ditree_envs import robots

    robots._REGISTRY.pop("rover")
    for env_id in spec.env_ids():
        gym.registry.pop(env_id, None)


def test_a_third_robot_needs_only_the_registry(third_robot):
    """Registered, a robot gets env ids, OMPL scalar hooks and its own planner defaults, with no
    planner edit."""
    import gymnasium as gym

    from ditree_envs.maze import Maze
    from ditree_envs.problem import PlanningProblem
    from planners.base import make_planner
    from planners.ompl_rrt import scalar_hooks

    assert "rover" in robot_names()
    assert gym.spec("RoverMaze-Race-v0").max_episode_steps == 50
    grid = np.ones((5, 5), dtype=np.int8)
    grid[1:4, 1:4] = 0
    maze = Maze(grid, 1.0, "open3")
    rover = third_robot.make_robot()
    problem = PlanningProblem(rover, maze, rover.start_state(maze.cell_to_world((1, 1))),
                              maze.cell_to_world((3, 3)), rover.goal_tolerance)
    assert scalar_hooks(problem).implementation == "python-scalar"
    pytest.importorskip("ompl")
    res = make_planner("rrt").plan(problem, 2.0, 0)
    assert (res.params["min_steps"], res.params["max_steps"]) == (4, 8)


def test_unknown_robot_errors_from_the_clis():
    from benchmarks.trials import ROBOT_ENVS, env_class
    from planners.learning.checkpoint import CheckpointError
    from planners.learning.sampler import default_checkpoint

    assert list(ROBOT_ENVS)[:2] == ["car", "ant"] and "rover" not in ROBOT_ENVS
    with pytest.raises(ValueError, match="unknown robot 'rover'; choose from car, ant"):
        env_class("rover")
    with pytest.raises(CheckpointError, match="no trained policy ships for robot 'rover'"):
        default_checkpoint("rover")
    from planners.learning.train import main

    with pytest.raises(SystemExit):
        main(["--robot", "rover"])


def test_policy_features_come_from_the_spec():
    from planners.learning.features import robot_features

    f = robot_features("car")
    s = np.arange(12.0).reshape(2, 6)
    np.testing.assert_array_equal(f.robot_obs(s), s[:, 3:6])
    assert f.cond_dim == 3 + 2 + 2 + 2
    with pytest.raises(ValueError, match="registered robots: car, ant"):
        robot_features("rover")


def test_a_checkpoint_for_another_robot_is_refused_clearly():
    from planners.learning.checkpoint import CheckpointError, load_checkpoint
    from planners.learning.sampler import default_checkpoint

    try:
        path = default_checkpoint("car")
    except CheckpointError:
        pytest.skip("no shipped car checkpoint in this checkout")
    with pytest.raises(CheckpointError, match="trained for robot 'car', not 'ant'; use a checkpoint "
                                              "trained for the ant"):
        load_checkpoint(path, robot="ant")
