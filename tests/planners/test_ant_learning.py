"""The ant's learning pipeline: features, its Minari layout, training, checkpoints, sampler, and
DP / DiTree on the ant (fast: tiny networks, short episodes, short budgets)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("gymnasium_robotics")

from ditree_envs.ant.robot import ANT  # noqa: E402
from ditree_envs.ant.spec import quaternion_rot6d  # noqa: E402
from ditree_envs.maze import Maze  # noqa: E402
from ditree_envs.problem import PlanningProblem  # noqa: E402
from planners.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint  # noqa: E402
from planners.learning.data import ChunkDataset, load_minari_episodes  # noqa: E402
from planners.learning.features import robot_features  # noqa: E402
from planners.learning.policy import FlowPolicy, mirror  # noqa: E402
from planners.learning.sampler import FlowSampler  # noqa: E402
from planners.learning.train import TrainConfig, fit, rollout, validation_problems  # noqa: E402

torch.set_num_threads(1)
ANT_F = robot_features("ant")
SMALL = ANT_F.model_config(widths=(16, 32), map_channels=(8, 8, 8), embed_dim=32).to_dict()


@pytest.fixture(scope="module")
def ant_episodes(tmp_path_factory):
    """Three short expert episodes written by ``ditree-dataset ant`` and read back."""
    pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from ditree_envs.experts.cli import main

    root = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    try:
        assert main(["ant", "--episodes", "3", "--seed", "4", "--dataset-id", "test/ant-tiny-v0",
                     "--max-steps", "80", "--batch-size", "3", "--no-progress"]) == 0
        episodes = load_minari_episodes("test/ant-tiny-v0", robot="ant")
        with pytest.raises(ValueError, match="another robot"):
            load_minari_episodes("test/ant-tiny-v0", robot="car")
    finally:
        mp.undo()
    return episodes


@pytest.fixture(scope="module")
def ant_trained(ant_episodes, tmp_path_factory):
    ds = ChunkDataset(ant_episodes, 16, ANT_F)
    cfg = TrainConfig(steps=30, batch_size=32, lr=3e-3, warmup_steps=5, checkpoint_every=30,
                      validate_every=0, mirror_p=0.0, execute_steps=2, model=SMALL)
    out = tmp_path_factory.mktemp("antrun")
    return fit(ds, ds, cfg, out, robot="ant", dataset_id="test/ant-tiny-v0", progress=False), ds, out


def test_rot6d_is_the_rotation_matrix():
    np.testing.assert_allclose(quaternion_rot6d([1.0, 0, 0, 0]), [1, 0, 0, 0, 1, 0], atol=1e-12)
    yaw = np.pi / 2  # (w, x, y, z) about z: x axis -> world y, y axis -> world -x
    q = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    np.testing.assert_allclose(quaternion_rot6d(q), [0, 1, 0, -1, 0, 0], atol=1e-12)
    rng = np.random.default_rng(0)
    for q in rng.standard_normal((5, 4)):
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q / np.linalg.norm(q))
        R = m.reshape(3, 3)
        np.testing.assert_allclose(quaternion_rot6d(q), np.r_[R[:, 0], R[:, 1]], atol=1e-9)


def test_ant_features_leave_out_the_position_and_the_yaw():
    s = ANT.start_state([4.0, 4.0], heading_deg=30.0)
    s[15:29] = np.arange(14) * 0.1  # some velocities
    t = s.copy()
    t[:2] += [8.0, -4.0]
    f = ANT_F.robot_obs(np.stack([s, t]))
    assert f.shape == (2, 29)
    np.testing.assert_array_equal(f[0], f[1])
    assert f[0, 0] == pytest.approx(s[2])
    np.testing.assert_allclose(f[0, 1:7], [1, 0, 0, 0, 1, 0], atol=1e-12)  # upright: no tilt
    # turning the ant (and its linear velocity) about z changes nothing the policy sees
    turned = ANT.start_state([4.0, 4.0], heading_deg=120.0)
    turned[15:29] = s[15:29]
    c, sn = np.cos(np.pi / 2), np.sin(np.pi / 2)
    turned[15:17] = [c * s[15] - sn * s[16], sn * s[15] + c * s[16]]
    np.testing.assert_allclose(ANT_F.robot_obs(turned), f[0], atol=1e-12)
    with pytest.raises(ValueError, match="29"):
        ANT_F.robot_obs(np.zeros((2, 6)))


def test_ant_view_is_in_the_yaw_frame():
    problem = _open_ant_problem()
    xy = problem.maze.cell_to_world((2, 2))
    s = np.stack([ANT.start_state(xy, heading_deg=h) for h in (0.0, 90.0)])
    goal = xy + [0.0, 6.0]  # north of the torso
    local_map, rel = ANT_F.view(ANT, problem.maze, s, goal)
    np.testing.assert_allclose(rel, [[0.0, 6.0], [6.0, 0.0]], atol=1e-9)  # left of yaw 0, ahead of yaw 90
    world = ANT.local_map(problem.maze, s)
    np.testing.assert_array_equal(local_map[0], world[0])
    # turned by 90 degrees: the forward axis (columns) of the second is the world's north (rows)
    np.testing.assert_array_equal(local_map[1], world[0].T[::-1, :])


def test_ant_goal_env_layout_and_samples(ant_episodes):
    ep = ant_episodes[0]
    assert ep.state.shape[1] == 29 and ep.local_map.shape[1:] == (16, 16)
    # the relative goal is in the torso's yaw frame; turned back it is one world point per episode
    h = ANT.heading(ep.state)
    c, sn = np.cos(h), np.sin(h)
    goal = ep.state[:, :2] + np.stack([c * ep.goal[:, 0] - sn * ep.goal[:, 1],
                                       sn * ep.goal[:, 0] + c * ep.goal[:, 1]], axis=-1)
    np.testing.assert_allclose(goal, np.broadcast_to(goal[0], goal.shape), atol=1e-5)
    ds = ChunkDataset(ant_episodes, 16, ANT_F)
    lm, obs, prev, rel, chunk = ds.batch(np.array([0, 1]))
    assert obs.shape == (2, 29) and chunk.shape == (2, 16, 8) and prev.shape == (2, 8)
    np.testing.assert_allclose(chunk[1, 0], ep.actions[1], rtol=1e-6)
    norm = ds.normalization(ANT.action_low, ANT.action_high)
    assert norm.lateral_action == -1 and norm.goal_scales == ANT_F.goal_scales
    with pytest.raises(ValueError, match="mirror"):
        mirror(lm, obs, prev, rel, chunk, norm=norm)
    with pytest.raises(ValueError, match="mirror"):
        ds.batch(np.array([0]), np.random.default_rng(0), mirror_p=1.0, norm=norm)


def test_ant_training_checkpoint_and_sampler(ant_trained, tmp_path):
    ckpt, ds, out = ant_trained
    loss = ckpt.training["final_train_loss"]
    assert np.isfinite(loss) and loss < 1.9  # from about 2 at the first step
    loaded = load_checkpoint(out / "final.pt", robot="ant")
    assert loaded.model_config.horizon == 16 and loaded.model_config.action_dim == 8
    with pytest.raises(CheckpointError, match="robot 'ant', not 'car'"):
        load_checkpoint(out / "final.pt", robot="car")
    # a checkpoint whose feature width does not fit the ant's features
    bad = load_checkpoint(out / "final.pt")
    bad.model_config.cond_dim += 1
    save_checkpoint(bad, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="robot features"):
        load_checkpoint(tmp_path / "bad.pt")

    policy = FlowPolicy.from_checkpoint(loaded, backend="torch")
    problem = validation_problems(["ValSmall"], robot="ant")["ValSmall"]
    sampler = FlowSampler(policy, robot="ant", goal_bias=1.0, execute_steps=2, edge_steps=8)
    starts = problem.start[None].repeat(3, 0)
    a = sampler.sample(problem, starts, problem.goal, rng=np.random.default_rng(1))
    b = sampler.sample(problem, starts, problem.goal, rng=np.random.default_rng(1))
    assert a.shape == (3, 8, 8) and np.isfinite(a).all() and np.abs(a).max() <= 1.0
    np.testing.assert_array_equal(a, b)
    with pytest.raises(CheckpointError, match="trained for robot 'ant'"):
        FlowSampler(policy, robot="car")
    runs = [rollout(policy, problem, n=2, max_steps=8, execute=2, rng=np.random.default_rng(0))
            for _ in range(2)]
    assert runs[0] == runs[1]


class _StandStill:
    """A stand-in for the ant's FlowPolicy: zero torques, so every rollout's outcome is known."""

    robot = "ant"

    def predict_action(self, obs, rng=None, noise=None):
        return np.zeros((len(obs["rel_goal"]), 16, 8))


def test_ant_rollout_outcomes_standing_still():
    """Goal 1 m away: reached at the first step; 10 m away: neither reached nor collided, the best
    distance the start's; sliding into a wall: a collision."""
    room = _open_ant_problem()
    xy = room.start[:2]

    def run(start, goal) -> dict:
        p = PlanningProblem(ANT, room.maze, start, np.asarray(goal, float), ANT.goal_tolerance)
        return rollout(_StandStill(), p, n=2, max_steps=8, execute=4, rng=np.random.default_rng(0))

    assert run(room.start, xy + [1.0, 0.0]) == {"success": 1.0, "collision": 0.0, "steps_to_goal": 1.0,
                                                 "best_distance": pytest.approx(1.0, abs=0.05)}
    far = run(room.start, xy + [8.0, 6.0])
    assert (far["success"], far["collision"], far["steps_to_goal"]) == (0.0, 0.0, None)
    assert far["best_distance"] == pytest.approx(10.0, abs=0.05)
    wall_x = room.maze.cell_to_world((1, 1))[0] - ANT.cell_size / 2  # the west wall of the room
    towards = ANT.start_state([wall_x + 1.25, xy[1]])
    towards[15] = -3.0  # torso sliding west at 3 m/s: the disc reaches the wall within a step
    near = run(towards, xy + [8.0, 6.0])
    assert (near["success"], near["collision"], near["steps_to_goal"]) == (0.0, 1.0, None)


def _open_ant_problem() -> PlanningProblem:
    grid = np.ones((5, 5), int)
    grid[1:4, 1:4] = 0
    maze = Maze.load(grid.tolist(), cell_size=ANT.cell_size, name="ant-room")
    start = ANT.start_state(maze.cell_to_world((1, 1)))
    return PlanningProblem(ANT, maze, start, maze.cell_to_world((3, 3)), ANT.goal_tolerance, name="ant-room")


def test_shipped_ant_checkpoint_plans_on_an_open_map():
    """DiTree and DP with the shipped ant policy on a 3 x 3-cell room (8 m apart diagonally, 11 m):
    every returned path is re-validated by the benchmark's checker (the maze-world replay included);
    DiTree succeeds in >= 90 %, DP on its one seed."""
    from benchmarks.validate import validate_solution
    from planners.base import make_planner
    from planners.learning.sampler import default_checkpoint

    try:
        default_checkpoint("ant")
    except CheckpointError:
        pytest.skip("no shipped ant checkpoint in this checkout")
    problem = _open_ant_problem()
    ditree = make_planner("ditree")
    wins = 0
    for seed in range(10):
        res = ditree.plan(problem, budget_s=10.0, seed=seed)
        if res.success:
            assert validate_solution(problem, res.actions, res.states).valid
            wins += 1
    assert wins >= 9
    res = make_planner("dp").plan(problem, budget_s=10.0, seed=0)  # about 1 s here
    assert res.success
    v = validate_solution(problem, res.actions, res.states)
    assert v.valid and "maze-world replay: no wall contact" in v.message, v.message


def test_ditree_sst_improves_the_ants_first_path_and_paths_validate():
    """The anytime planner on the ant (MuJoCo propagation, kept prefixes, no top speed for the
    cost-to-go bound): a validated path, a cost history whose last entry is the returned path's
    duration or worse, and follow attempts (the ant's kind of shortcut)."""
    from benchmarks.validate import validate_solution
    from planners.base import make_planner
    from planners.learning.sampler import default_checkpoint

    try:
        default_checkpoint("ant")
    except CheckpointError:
        pytest.skip("no shipped ant checkpoint in this checkout")
    problem = _open_ant_problem()
    budget = 8.0
    res = make_planner("ditree-sst").plan(problem, budget_s=budget, seed=1)
    assert res.success and res.cost_metric == "duration_s"
    assert validate_solution(problem, res.actions, res.states).valid
    costs = [c for _, c in res.cost_history]
    assert costs == sorted(costs, reverse=True) and res.path_duration_s <= costs[-1] + 1e-9
    # shortcuts get a share of the time after the first path; on a loaded machine (a CI run beside
    # benchmarks) the first path can take most of the budget, and then there is none to share
    if res.cost_history[0][0] < budget - 2.0:  # [elapsed, cost] of the first path
        assert res.extra["follow_batches"] > 0  # the ant follows (its splices never match a state)
        assert res.extra["shortcut_batches"] == 0


def test_shipping_halves_a_large_checkpoint(ant_trained, tmp_path):
    from planners.learning.train import ship_checkpoint

    _, _, out = ant_trained
    dst = ship_checkpoint(out / "final.pt", tmp_path / "shipped.pt", max_mb=0.0)
    shipped = load_checkpoint(dst, robot="ant")
    assert all(v.dtype == torch.float16 for v in shipped.state_dict.values() if v.is_floating_point())
    assert dst.stat().st_size < 0.6 * (out / "final.pt").stat().st_size
    full = FlowPolicy.from_checkpoint(out / "final.pt", backend="torch")
    half = FlowPolicy.from_checkpoint(shipped, backend="torch")
    problem = validation_problems(["ValSmall"], robot="ant")["ValSmall"]
    obs = FlowSampler(full, robot="ant").observations(problem, problem.start[None], problem.goal)
    noise = np.random.default_rng(0).standard_normal((1, 16, 8))
    np.testing.assert_allclose(half.predict_action(obs, noise=noise), full.predict_action(obs, noise=noise),
                               atol=0.02)
