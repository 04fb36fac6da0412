"""PointMaze: the closed-form ball against gymnasium-robotics' MuJoCo env, the env's API and hooks,
the expert and the registry entry."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium_robotics")

import ditree_envs  # noqa: E402,F401
from ditree_envs.maze import Maze  # noqa: E402
from ditree_envs.point.robot import BALL_RADIUS, COLLISION_RADIUS, MASS, POINT, V_CLIP, step_scalar  # noqa: E402
from ditree_envs.robots import get_robot  # noqa: E402

OPEN = [[1] * 9] + [[1] + [0] * 7 + [1] for _ in range(7)] + [[1] * 9]


def _inner_env(grid):
    from ditree_envs.ant.robot import import_gymnasium_robotics

    gr = import_gymnasium_robotics("envs.maze.point_maze")
    env = gr.PointMazeEnv(maze_map=grid, continuing_task=False)
    env.position_noise_range = 0.0
    return env


def test_model_constants_are_point_xml_s():
    env = _inner_env(OPEN)
    m = env.point_env.model
    assert m.body_mass[1] == pytest.approx(MASS, rel=1e-12)
    ball = m.geom("particle_geom").id
    assert m.geom_size[ball, 0] == BALL_RADIUS
    # the collision disc keeps the ball out of MuJoCo's contact margin of every wall
    assert COLLISION_RADIUS >= BALL_RADIUS + m.geom_margin.max()
    assert np.all(m.dof_damping == 1.0) and m.opt.timestep == POINT.dt
    assert np.all(m.actuator_gear[:, 0] == 100.0)
    assert get_robot("point").footprint == ((0.0, pytest.approx(COLLISION_RADIUS, abs=1e-12)),)


def test_closed_form_matches_mujoco_stepping_gymnasium_robotics_env():
    """Random forces (some outside [-1, 1]) drive the ball past the 5 m/s clip and back; the
    closed form stays within 1e-12 of MuJoCo as long as the ball touches no wall."""
    env = _inner_env([[1] * 41] + [[1] + [0] * 39 + [1] for _ in range(39)] + [[1] * 41])
    obs, _ = env.reset(seed=0, options={"reset_cell": np.array([20, 20]), "goal_cell": np.array([1, 1])})
    rng = np.random.default_rng(3)
    acts = np.where(np.arange(400)[:, None] % 100 < 50, rng.uniform(-1.3, 1.3, (400, 2)), -0.4)
    ours = POINT.propagate(obs["observation"][None], acts[None])[0]
    theirs = [obs["observation"]]
    for a in acts:
        theirs.append(env.step(a)[0]["observation"])
    theirs = np.asarray(theirs)
    assert np.abs(theirs[:, 2:]).max() > V_CLIP  # the clip was exercised
    np.testing.assert_allclose(ours, theirs, atol=1e-12, rtol=0)
    s = list(obs["observation"])
    for a in acts[:50]:
        s = step_scalar(s, a)
    np.testing.assert_allclose(s, ours[50], atol=1e-12, rtol=0)


def test_env_ids_check_env_and_a_planned_path_replays():
    from gymnasium.utils.env_checker import check_env

    assert "PointMaze-Warehouse1-v0" in gym.registry and "PointMaze-Procedural-v0" in gym.registry
    env = gym.make("PointMaze-Race-v0").unwrapped
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    problem = env.planning_problem()
    assert problem.start[2:].tolist() == [0.0, 0.0] and obs["local_map"].shape == (20, 20)
    assert info["distance_to_goal"] == pytest.approx(np.hypot(*(problem.goal - problem.start[:2])))
    snapshot = env.get_state()
    acts = np.tile([[0.3, 0.0]], (30, 1))
    traj = problem.propagate(problem.start[None], acts[None])[0]
    for a in acts:
        obs, r, term, trunc, info = env.step(a)
    np.testing.assert_allclose(obs["observation"], traj[-1], atol=1e-12)
    env.set_state(snapshot)
    np.testing.assert_array_equal(env.robot_state(), problem.start)
    env.set_state(traj[10])
    np.testing.assert_array_equal(env.robot_state(), traj[10])
    with pytest.raises(ValueError, match="NaN"):
        env.step([np.nan, 0.0])
    with pytest.raises(ValueError, match="shape"):
        env.step([0.0, 0.0, 0.0])
    assert env.render() is None
    assert gym.make("PointMaze-ValSmall-v0", render_mode="rgb_array").unwrapped.render().ndim == 3


def test_a_wall_hit_ends_the_episode_with_minus_one():
    env = gym.make("PointMaze-v0", maze_map=OPEN, start_cell=(1, 1), goal_cell=(7, 7)).unwrapped
    env.reset(seed=0)
    for _ in range(200):
        obs, r, term, _, info = env.step([-1.0, 0.0])
        if term:
            break
    assert term and r == -1.0 and info["collision"]
    with pytest.raises(RuntimeError, match="episode ended"):
        env.step([0.0, 0.0])


def test_procedural_env_same_seed_same_map():
    env = gym.make("PointMaze-Procedural-v0").unwrapped
    a, _ = env.reset(seed=5)
    grid_a = env.maze.grid.copy()
    env.reset(seed=6)
    b, _ = env.reset(seed=5)
    np.testing.assert_array_equal(env.maze.grid, grid_a)
    np.testing.assert_array_equal(a["observation"], b["observation"])


def test_expert_episodes_succeed_and_replay_in_the_env():
    from ditree_envs.experts.car_expert import GenerationReport
    from ditree_envs.experts.point_expert import generate

    maze = Maze.load("D4RL_large", cell_size=1.0)
    report = GenerationReport()
    episodes = [ep for batch in generate(maze, 40, 0, report=report) for ep in batch]
    assert len(episodes) == 40 and report.attempts <= 44
    ep = episodes[0]
    env = gym.make("PointMaze-Train-v0").unwrapped
    env.reset(seed=0, options={"start_cell": ep.plan.start_cell, "goal_cell": ep.plan.goal_cell})
    for a in ep.actions:
        obs, r, term, _, info = env.step(a)
    assert term and r == 1.0 and info["success"]
    np.testing.assert_allclose(obs["observation"], ep.states[-1], atol=1e-9)


def test_scenarios_come_from_the_car_tables_and_rrt_plans():
    pytest.importorskip("ompl")
    from benchmarks.trials import make_problem
    from ditree_envs.scenarios import get_scenario
    from planners import make_planner

    sc = get_scenario("ValSmall", robot="point")
    assert sc == get_scenario("ValSmall", robot="car")
    problem = make_problem("point", sc, seed=0)
    res = make_planner("rrt-uniform").plan(problem, 20.0, 0)
    assert res.success
    states = problem.propagate(problem.start[None], np.asarray(res.actions)[None])[0]
    assert problem.is_valid(states).all() and problem.goal_reached(states[-1:])[0]


def test_shipped_policy_plans_with_ditree_and_refuses_another_robot():
    pytest.importorskip("onnxruntime")
    from benchmarks.trials import make_problem
    from ditree_envs.scenarios import get_scenario
    from planners import make_planner
    from planners.learning.checkpoint import CheckpointError, load_checkpoint
    from planners.learning.sampler import default_checkpoint

    path = default_checkpoint("point")
    assert path.name == "pointmaze.pt"
    with pytest.raises(CheckpointError, match="'point'"):
        load_checkpoint(path, robot="car")
    problem = make_problem("point", get_scenario("ValSmall", robot="point"), seed=0)
    solved = 0
    for seed in range(3):
        res = make_planner("ditree").plan(problem, 20.0, seed)
        if res.success:
            solved += 1
            states = problem.propagate(problem.start[None], np.asarray(res.actions)[None])[0]
            assert problem.is_valid(states).all() and problem.goal_reached(states[-1:])[0]
    assert solved == 3
