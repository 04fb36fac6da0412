"""Procedural map families: closed border and one connected region for every family, the same
maps from the same seed in another process, scenarios far enough apart in cells the robot fits,
and errors that name the problem."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ditree_envs import Maze, read_scenario_file
from ditree_envs.car.robot import CAR
from ditree_envs.procedural import (
    FAMILIES,
    GenerationError,
    draw_scenario,
    generate_batch,
    generate_map,
    map_rng,
    repair,
    write_batch,
)


def _flood_one_region(grid: np.ndarray) -> bool:
    """True when a breadth-first flood from one free cell reaches every free cell."""
    maze = Maze(grid)
    free = maze.free_cells()
    dist = maze.cell_distances(tuple(free[0]))
    return bool(np.isfinite(dist[grid == 0]).all())


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("size", [(12, 12), (31, 17), (20, 28)])
def test_every_family_is_closed_and_connected(family, size):
    for seed in (0, 1, 2):
        maze, spec = generate_map(family, seed, 0, size=size)
        g = maze.grid
        assert g.shape == (size[1], size[0]) and spec.family == family
        assert g[[0, -1], :].all() and g[:, [0, -1]].all()
        assert set(np.unique(g)) == {0, 1}
        assert _flood_one_region(g)
        assert (g[1:-1, 1:-1] == 0).mean() >= 0.25


def test_default_sizes_and_densities_stay_connected():
    for i in range(40):
        maze, spec = generate_map(FAMILIES[i % len(FAMILIES)], 11, i)
        assert 12 <= spec.width <= 31 and 12 <= spec.height <= 31
        assert _flood_one_region(maze.grid)


def test_maze_perfect_and_braided_and_corridor_widths():
    from ditree_envs.procedural import _maze

    for c in (1, 2, 3):
        perfect = _maze(map_rng(0), 25, 25, density=1.0, corridor=c)
        braided = _maze(map_rng(0), 25, 25, density=0.0, corridor=c)
        assert _flood_one_region(perfect) and _flood_one_region(braided)
        assert (braided == 0).sum() > (perfect == 0).sum()  # braiding only opens walls
        # a perfect maze is a tree of units: free cells = units * c^2 + (units - 1) * c passages
        n = (24 // (c + 1)) ** 2
        assert (perfect == 0).sum() == n * c * c + (n - 1) * c


def test_repair_joins_pockets_and_fills_crumbs():
    g = np.ones((7, 9), dtype=np.uint8)
    g[1:6, 1:4] = 0   # main region, 15 cells
    g[1:3, 5:8] = 0   # a 6-cell pocket behind a single wall column
    g[5, 7] = 0       # a 1-cell crumb
    out = repair(g, map_rng(0))
    assert _flood_one_region(out)
    assert (out[1:3, 5:8] == 0).all() and out[5, 7] == 1
    assert (out == 0).sum() == 15 + 6 + 1  # one wall cell opened


def _files_hash(out: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(out.rglob("*.csv")):
        h.update(f.relative_to(out).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def test_same_seed_same_files_in_another_process(tmp_path):
    families = list(FAMILIES)
    code = ("import sys; from ditree_envs.procedural import generate_batch, write_batch; "
            f"write_batch(sys.argv[1], *generate_batch({families!r}, 10, 123))")
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "a")], check=True)
    write_batch(tmp_path / "b", *generate_batch(families, 10, 123))
    write_batch(tmp_path / "c", *generate_batch(families, 10, 124))
    assert len(list((tmp_path / "a" / "maps").iterdir())) == 10
    assert _files_hash(tmp_path / "a") == _files_hash(tmp_path / "b")
    assert _files_hash(tmp_path / "a") != _files_hash(tmp_path / "c")


def test_map_depends_on_seed_and_index_only():
    a, _ = generate_map("rooms", 5, 3)
    maps, _ = generate_batch(["maze", "forest", "mixed", "rooms"], 4, 5)
    np.testing.assert_array_equal(a.grid, maps[3][0].grid)


@pytest.mark.parametrize("robot", ["car", "ant"])
def test_scenarios_fit_the_robot_and_are_far_apart(robot, tmp_path):
    if robot == "ant":
        pytest.importorskip("mujoco")
    maps, rows = generate_batch(list(FAMILIES), 10, 9, robot=robot, min_distance=8)
    out = write_batch(tmp_path / "gen", maps, rows)
    table = read_scenario_file(out / "scenarios.csv")
    assert [s.name for s in table] == [m.name for m, _ in maps]
    from ditree_envs.procedural import get_robot

    bot = get_robot(robot)
    for sc in table:
        maze = sc.maze(bot.cell_size)
        assert maze.cell_distances(sc.goal_cell)[sc.start_cell] >= 8
        start = bot.start_state(maze.cell_to_world(sc.start_cell), sc.start_heading_deg)
        goal = bot.start_state(maze.cell_to_world(sc.goal_cell), 0.0)
        assert not bot.in_collision(maze, np.stack([start, goal])).any()
        assert 0 <= sc.start_heading_deg < 360


def test_scenario_cells_exclude_cells_the_footprint_does_not_fit():
    class Wide:  # a made-up robot whose footprint fits only cells with free cells all around
        name = "wide"

        def start_state(self, xy, deg):
            return CAR.start_state(xy, deg)

        def in_collision(self, maze, states):
            s = np.asarray(states)
            hits = [CAR.in_collision(maze, s + np.array([dx, dy, 0, 0, 0, 0]))
                    for dx in (-0.9, 0.0, 0.9) for dy in (-0.9, 0.0, 0.9)]
            return np.any(hits, axis=0)

    maze, _ = generate_map("warehouse", 2, 0, size=(20, 20))
    for k in range(5):
        row = draw_scenario(maze, Wide(), map_rng(2, k), min_distance=3)
        for r, c in (row.start_cell, row.goal_cell):
            assert not maze.grid[r - 1:r + 2, c - 1:c + 2].any()


@pytest.mark.parametrize("kwargs, words", [
    (dict(families=["mazes"], count=2, seed=0), "unknown map family 'mazes'"),
    (dict(families=["forest"], count=1, seed=0, density=0.8), "leaves no connected free region"),
    (dict(families=["forest"], count=1, seed=0, density=1.5), "density must be in [0, 1]"),
    (dict(families=["rooms"], count=1, seed=0, size=(6, 20)), "too small for family 'rooms'"),
    (dict(families=["maze"], count=1, seed=0, size=(5, 5), min_distance=20), "too small for the car"),
    (dict(families=["maze"], count=0, seed=0), "count must be at least 1"),
    (dict(families=["maze"], count=1, seed=2**32), "a batch seed must be in [0, 2^32)"),
    (dict(families=["maze"], count=1, seed=0, size="20by20"), "WIDTHxHEIGHT"),
    (dict(families=["maze"], count=1, seed=0, robot="boat"), "unknown robot 'boat'"),
])
def test_bad_input_names_the_problem(kwargs, words):
    with pytest.raises(GenerationError) as err:
        generate_batch(**kwargs)
    assert words in str(err.value)


def test_write_refuses_an_existing_folder_and_leaves_no_partial_output(tmp_path, monkeypatch):
    maps, rows = generate_batch(["maze"], 2, 0)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep")
    with pytest.raises(GenerationError, match="already exists"):
        write_batch(tmp_path / "full", maps, rows)
    import ditree_envs.procedural as proc

    def boom(*a, **k):
        raise KeyboardInterrupt  # as a kill in the middle of writing

    monkeypatch.setattr(proc, "grid_csv", boom)
    with pytest.raises(KeyboardInterrupt):
        write_batch(tmp_path / "gen", maps, rows)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full"]


# --- the procedural envs ------------------------------------------------------------------
PROCEDURAL_IDS = ["CarMaze-Procedural-v0", "AntMaze-Procedural-v0"]


def _make(env_id):
    if env_id.startswith("Ant"):
        pytest.importorskip("mujoco")
        pytest.importorskip("gymnasium_robotics")
    import gymnasium as gym

    return gym.make(env_id)


@pytest.mark.parametrize("env_id", PROCEDURAL_IDS)
def test_procedural_env_same_seed_same_map(env_id):
    env = _make(env_id)
    u = env.unwrapped
    obs_a, _ = env.reset(seed=5)
    grid_a, problem_a = u.maze.grid.copy(), u.planning_problem()
    env.reset(seed=6)
    grid_b = u.maze.grid.copy()
    env.reset()  # no seed: the next map from the env's generator
    obs_c, _ = env.reset(seed=5)
    np.testing.assert_array_equal(u.maze.grid, grid_a)
    np.testing.assert_array_equal(u.planning_problem().start, problem_a.start)
    np.testing.assert_array_equal(u.planning_problem().goal, problem_a.goal)
    assert grid_a.shape != grid_b.shape or not np.array_equal(grid_a, grid_b)
    assert _flood_one_region(grid_a)
    assert not u.planning_problem().robot.in_collision(u.maze, problem_a.start[None])[0]
    env.close()


@pytest.mark.parametrize("env_id", PROCEDURAL_IDS)
def test_procedural_env_options_choose_family_and_size(env_id):
    env = _make(env_id)
    u = env.unwrapped
    for family in FAMILIES:
        env.reset(seed=1, options={"family": family, "size": "18x13"})
        assert u.maze.shape == (13, 18) and u.scenario_name.startswith(f"{family}-")
        assert u.planning_problem().name == u.scenario_name
        _, _, term, trunc, info = env.step(env.action_space.sample())
        assert "success" in info
    with pytest.raises(GenerationError, match="unknown map family 'cave'"):
        env.reset(options={"family": "cave"})
    with pytest.raises(GenerationError, match="larger than this env's largest side"):
        env.reset(options={"size": (40, 12)})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"start_cell": (1, 1)})
    env.close()


def test_procedural_env_constructor_checks_families():
    import gymnasium as gym

    with pytest.raises(GenerationError, match="unknown map family 'lake'"):
        gym.make("CarMaze-Procedural-v0", families=["maze", "lake"])
    env = gym.make("CarMaze-Procedural-v0", families=["forest"], sides=(12, 14), density=0.1)
    env.reset(seed=0)
    assert env.unwrapped.scenario_name.startswith("forest-") and max(env.unwrapped.maze.shape) <= 14


def test_procedural_env_renders_the_current_map():
    import gymnasium as gym

    env = gym.make("CarMaze-Procedural-v0", render_mode="rgb_array")
    for seed in (0, 1):
        env.reset(seed=seed)
        h, w = env.unwrapped.maze.shape
        assert env.render().shape == (40 * h, 40 * w, 3)  # 40 px per 1 m cell
