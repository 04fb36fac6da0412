"""The learning pipeline: data, normalisation, training, checkpoints, policy and sampler (fast)."""

from __future__ import annotations

import dataclasses
import importlib.util

import gymnasium as gym
import numpy as np
import pytest
import torch

import ditree_envs  # noqa: F401  (registers the env ids)
from ditree_envs.car.env import CarMazeEnv
from ditree_envs.car.robot import CAR
from planners.learning import checkpoint as ckpt_mod
from planners.learning.checkpoint import (
    Checkpoint,
    CheckpointError,
    build_model,
    load_checkpoint,
    save_checkpoint,
)
from planners.learning.data import ChunkDataset, Episode, load_minari_episodes, split_episodes
from planners.learning.model import FlowNet, ModelConfig
from planners.learning.policy import FlowPolicy, Normalization, condition_features, mirror
from planners.learning.sampler import FlowSampler
from planners.learning.train import TrainConfig, _val_loss, fit, main, rollout, validation_problems

torch.set_num_threads(1)
SMALL = ModelConfig(widths=(16, 32), map_channels=(8, 8, 8), embed_dim=32).to_dict()


def _expert_episodes(n: int = 6, steps: int = 120) -> list[Episode]:
    """Crude goal-seeking episodes in an open room with one block (enough structure to learn)."""
    grid = np.zeros((12, 12), int)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 1
    grid[5:7, 5:7] = 1
    env = CarMazeEnv(maze_map=grid.tolist())
    episodes = []
    for i in range(n):
        obs, _ = env.reset(seed=i)
        rows = {"state": [obs["state"]], "goal": [obs["goal"]], "local_map": [obs["local_map"]]}
        actions = []
        for _ in range(steps):
            g, s = obs["goal"], obs["state"]
            a = np.array([np.clip(5.0 * (1.5 - s[3]), -10, 10),
                          np.clip(3.0 * np.arctan2(g[1], g[0]) - 8.0 * s[5], -2, 2)])
            obs, _, term, _, _ = env.step(a)
            for k in rows:
                rows[k].append(obs[k])
            actions.append(a)
            if term:
                break
        episodes.append(Episode(*(np.array(rows[k]) for k in ("state", "goal", "local_map")),
                                np.array(actions)))
    return episodes


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return _expert_episodes()


@pytest.fixture(scope="module")
def dataset(episodes) -> ChunkDataset:
    return ChunkDataset(episodes, 64)


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    """A small model fitted for a few steps, and its run folder."""
    out = tmp_path_factory.mktemp("run")
    cfg = TrainConfig(steps=40, batch_size=64, lr=3e-3, warmup_steps=5, checkpoint_every=20,
                      validate_every=0, model=SMALL)
    return fit(dataset, dataset, cfg, out, dataset_id="test/synthetic-v0", progress=False), out, cfg


# --- data ---------------------------------------------------------------------------------------
def test_minari_round_trip(episodes, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    from minari.data_collector import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = gym.make("CarMaze-Train-v0")
    buffers = []
    for i, ep in enumerate(episodes[:3]):
        T = len(ep.actions)
        rewards = np.zeros(T)
        buffers.append(EpisodeBuffer(id=i, observations={"state": ep.state, "goal": ep.goal,
                                                         "local_map": ep.local_map},
                                     actions=ep.actions, rewards=rewards, terminations=np.zeros(T, bool),
                                     truncations=np.zeros(T, bool), infos={}))
    # one collided episode (negative final reward) that the loader must skip
    bad = episodes[3]
    T = len(bad.actions)
    buffers.append(EpisodeBuffer(id=3, observations={"state": bad.state, "goal": bad.goal,
                                                     "local_map": bad.local_map},
                                 actions=bad.actions, rewards=np.r_[np.zeros(T - 1), -1.0],
                                 terminations=np.r_[np.zeros(T - 1, bool), True],
                                 truncations=np.zeros(T, bool), infos={}))
    minari.create_dataset_from_buffers("test/tiny-v0", buffers, observation_space=env.observation_space,
                                       action_space=env.action_space, algorithm_name="test",
                                       author="t", author_email="t@t", code_permalink="none",
                                       description="tiny", data_format="hdf5")
    loaded = load_minari_episodes("test/tiny-v0")
    assert len(loaded) == 3
    np.testing.assert_allclose(loaded[1].actions, episodes[1].actions, rtol=1e-6)
    with pytest.raises(FileNotFoundError, match="ditree-dataset"):
        load_minari_episodes("test/absent-v0")


def test_samples_previous_action_and_padding(episodes, dataset):
    k = next(i for i, e in enumerate(episodes) if len(e.actions) >= 64)
    ep = episodes[k]
    T = len(ep.actions)
    o = sum(len(e.actions) for e in episodes[:k])
    lm, obs, prev, goal, chunk = dataset.batch(np.array([o, o + 1, o + T - 1]))
    np.testing.assert_array_equal(prev[0], 0.0)  # zeros at t = 0, physical units
    np.testing.assert_allclose(prev[1], ep.actions[0], rtol=1e-6)
    np.testing.assert_allclose(chunk[0], ep.actions[:64], rtol=1e-6)
    np.testing.assert_allclose(chunk[2], np.repeat(ep.actions[-1:], 64, 0), rtol=1e-6)  # padded tail
    np.testing.assert_allclose(lm[1], ep.local_map[1])
    np.testing.assert_allclose(obs[1], ep.state[1, 3:6], rtol=1e-6)
    np.testing.assert_allclose(goal[1], ep.goal[1], rtol=1e-6)
    assert len(dataset) == sum(len(e.actions) for e in episodes)
    tr, va = split_episodes(episodes, 0.2, seed=0)
    assert len(tr) + len(va) == len(episodes) and va


def test_mirror_is_a_reflection(dataset):
    norm = dataset.normalization(CAR.action_low, CAR.action_high)
    raw = dataset.batch(np.arange(10))
    m = mirror(*raw, norm=norm)
    np.testing.assert_array_equal(m[0], raw[0][:, ::-1, :])
    np.testing.assert_allclose(m[3][:, 1], -raw[3][:, 1])
    np.testing.assert_allclose(m[1][:, 2], -raw[1][:, 2])
    np.testing.assert_allclose(m[4][..., 1], -raw[4][..., 1])
    np.testing.assert_allclose(m[4][..., 0], raw[4][..., 0])
    for a, b in zip(mirror(*m, norm=norm), raw):
        np.testing.assert_array_equal(a, b)
    aug = dataset.batch(np.arange(200), np.random.default_rng(0), 0.5, norm)
    flipped = ~np.isclose(aug[3][:, 1], dataset.batch(np.arange(200))[3][:, 1])
    assert 0.2 < flipped.mean() < 0.8


def test_map_mirror_matches_the_world(dataset):
    """The flipped crop of a state equals the crop of the state reflected about its heading."""
    from ditree_envs.maze import Maze

    grid = np.ones((9, 9), int)
    grid[1:8, 1:8] = 0
    grid[3, 5] = 1  # asymmetric obstacles near a car at the centre facing +x
    grid[6, 4] = 1
    maze = Maze.load(grid.tolist())
    s = np.array([[0.3, 0.1, 0.0, 0, 0, 0]])
    s_ref = np.array([[0.3, -0.1, 0.0, 0, 0, 0]])  # reflected about the world x-axis
    maze_ref = Maze.load(grid[::-1].tolist())  # row r <-> row H-1-r is y <-> -y
    assert not np.array_equal(CAR.local_map(maze, s)[0], CAR.local_map(maze, s)[0][::-1])
    np.testing.assert_array_equal(CAR.local_map(maze, s)[0][::-1], CAR.local_map(maze_ref, s_ref)[0])


# --- normalisation and features -------------------------------------------------------------------
def test_normalization_from_data_and_features(dataset):
    norm = dataset.normalization(CAR.action_low, CAR.action_high)
    np.testing.assert_allclose(norm.action_mean[0], dataset.actions[:, 0].mean(), rtol=1e-5)
    np.testing.assert_allclose(norm.action_std[0], dataset.actions[:, 0].std(), rtol=1e-5)
    np.testing.assert_allclose(norm.robot_obs_mean[:2], dataset.robot_obs[:, :2].mean(0), rtol=1e-5)
    assert norm.action_mean[1] == 0 and norm.robot_obs_mean[2] == 0  # lateral dims, mirrored data
    assert Normalization.from_dict(norm.to_dict()).to_dict() == norm.to_dict()
    raw = dataset.batch(np.arange(64))
    m, c = condition_features(norm, *raw[:4])
    assert set(np.unique(m)) <= {-1.0, 1.0} and m.dtype == np.float32
    assert c.shape == (64, 9) and np.isfinite(c).all()
    np.testing.assert_allclose(c[0, 3:5], -norm.action_mean / norm.action_std, rtol=1e-6)  # prev = 0
    np.testing.assert_allclose(np.linalg.norm(c[:, 5:7], axis=1), 1.0, atol=0.05)  # goal direction


def test_bad_normalization_rejected():
    with pytest.raises(ValueError, match="positive"):
        Normalization(np.zeros(2), np.zeros(2), np.zeros(3), np.ones(3), [-1, -1], [1, 1])


# --- training -------------------------------------------------------------------------------------
def test_few_steps_lower_the_loss(trained, dataset):
    ckpt, out, cfg = trained
    device = torch.device("cpu")
    untrained = FlowNet(ModelConfig.from_dict(SMALL))
    norm = Normalization.from_dict(ckpt.normalization)
    before = _val_loss(untrained, dataset, norm, cfg, device)
    after = _val_loss(build_model(ckpt), dataset, norm, cfg, device)
    assert after < 0.85 * before, (before, after)
    assert (out / "loss.png").stat().st_size > 1000
    assert (out / "last.pt").exists() and (out / "final.pt").exists()
    assert ckpt.training["steps"] == 40 and ckpt.dataset_id == "test/synthetic-v0"


def test_training_resumes(dataset, tmp_path):
    cfg = TrainConfig(steps=4, batch_size=16, warmup_steps=2, checkpoint_every=2, validate_every=0,
                      model=SMALL)
    fit(dataset, None, cfg, tmp_path, dataset_id="d-v0", progress=False)
    first = torch.load(tmp_path / "last.pt", weights_only=True)
    ck = fit(dataset, None, dataclasses.replace(cfg, steps=6), tmp_path, dataset_id="d-v0", progress=False)
    state = torch.load(tmp_path / "last.pt", weights_only=True)
    assert state["step"] == 6 and len(state["history"]["loss"]) == 6
    assert state["history"]["loss"][:4] == first["history"]["loss"]
    assert ck.training["steps"] == 6
    with pytest.raises(SystemExit, match="another run"):
        fit(dataset, None, cfg, tmp_path, dataset_id="other-v0", progress=False)


def test_train_cli_names_a_missing_dataset(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    with pytest.raises(SystemExit):
        main(["ant", "--dataset", "test/absent-v0", "--out", str(tmp_path / "run")])
    assert "test/absent-v0" in capsys.readouterr().err


def test_validation_rollouts_run(trained):
    ckpt = trained[0]
    policy = FlowPolicy.from_checkpoint(ckpt, backend="torch")
    problem = validation_problems(["ValSmall"])["ValSmall"]
    runs = [rollout(policy, problem, n=4, max_steps=48, execute=8, rng=np.random.default_rng(0))
            for _ in range(2)]
    assert set(runs[0]) == {"success", "collision", "best_distance", "steps_to_goal"}
    assert runs[0] == runs[1]  # the policy's noise comes from rng alone


class ScriptedPolicy:
    """A stand-in for FlowPolicy that always proposes one action, held: outcomes known in advance."""

    def __init__(self, robot: str, action, horizon: int = 64):
        self.robot = robot
        self.action = np.asarray(action, dtype=np.float64)
        self.horizon = horizon

    def predict_action(self, obs, rng=None, noise=None):
        return np.tile(self.action, (len(obs["rel_goal"]), self.horizon, 1))


def _room(rows: list[str]):
    from ditree_envs.maze import Maze
    from ditree_envs.problem import PlanningProblem

    maze = Maze.load([[int(c) for c in row] for row in rows], name="room")
    return PlanningProblem(CAR, maze, CAR.start_state(maze.cell_to_world((2, 1))),
                           maze.cell_to_world((2, 9)), CAR.goal_tolerance, name="room")


ROOM = ["1" * 12] + ["1" + "0" * 10 + "1"] * 3 + ["1" * 12]
WALLED = [row[:5] + "1" + row[6:] for row in ROOM]  # a wall across the room at column 5


def test_rollout_outcomes_on_scripted_drives():
    """Full throttle straight at the goal: reached at a known step; through a wall: a collision,
    the best distance being the closest approach before it; standing still: neither."""
    full = ScriptedPolicy("car", [10.0, 0.0])
    room, walled = _room(ROOM), _room(WALLED)
    path = room.propagate(room.start[None], np.tile([10.0, 0.0], (300, 1))[None])[0]
    k = int(np.argmax(room.goal_reached(path)))
    bad = int(np.argmax(~walled.is_valid(path)))
    assert 0 < bad < k < 300
    res = rollout(full, room, n=3, max_steps=300, execute=8, rng=np.random.default_rng(0))
    assert res == {"success": 1.0, "collision": 0.0, "steps_to_goal": float(k),
                   "best_distance": pytest.approx(float(room.goal_distance(path[k])))}
    res = rollout(full, walled, n=3, max_steps=300, execute=8, rng=np.random.default_rng(0))
    assert (res["success"], res["collision"], res["steps_to_goal"]) == (0.0, 1.0, None)
    assert res["best_distance"] == pytest.approx(float(walled.goal_distance(path[bad])))
    still = rollout(ScriptedPolicy("car", [0.0, 0.0]), room, n=2, max_steps=48, execute=8,
                    rng=np.random.default_rng(0))
    assert (still["success"], still["collision"], still["steps_to_goal"]) == (0.0, 0.0, None)
    assert still["best_distance"] == pytest.approx(float(room.goal_distance(room.start)))


# --- checkpoints ----------------------------------------------------------------------------------
def test_checkpoint_round_trip(trained, tmp_path):
    ckpt = trained[0]
    path = save_checkpoint(ckpt, tmp_path / "p.pt")
    loaded = load_checkpoint(path, robot="car")
    assert loaded.normalization == ckpt.normalization
    assert loaded.model_config == ckpt.model_config
    assert loaded.dataset_id == ckpt.dataset_id and loaded.training["steps"] == 40
    a = FlowPolicy.from_checkpoint(ckpt, backend="torch")
    b = FlowPolicy.from_checkpoint(path, backend="torch")
    obs = _obs(5)
    noise = np.random.default_rng(1).standard_normal((5, 64, 2))
    np.testing.assert_array_equal(a.predict_action(obs, noise=noise), b.predict_action(obs, noise=noise))
    assert b.norm.to_dict() == ckpt.normalization  # the stored statistics are what the policy uses


def test_checkpoint_errors(trained, tmp_path):
    ckpt = trained[0]
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "absent.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(tmp_path / "junk.pt")
    good = save_checkpoint(ckpt, tmp_path / "good.pt")
    (tmp_path / "cut.pt").write_bytes(good.read_bytes()[:2000])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(tmp_path / "cut.pt")
    with pytest.raises(CheckpointError, match="robot 'car', not 'ant'"):
        load_checkpoint(good, robot="ant")
    payload = ckpt.to_payload()
    payload["format_version"] = ckpt_mod.FORMAT_VERSION + 1
    torch.save(payload, tmp_path / "v.pt")
    with pytest.raises(CheckpointError, match="format version"):
        load_checkpoint(tmp_path / "v.pt")
    wrong_map = dataclasses.replace(ckpt, model_config=dataclasses.replace(ckpt.model_config, map_size=16))
    save_checkpoint(wrong_map, tmp_path / "m.pt")
    with pytest.raises(CheckpointError, match="map_size"):
        load_checkpoint(tmp_path / "m.pt", robot="car")
    other = FlowNet(ModelConfig.from_dict({**SMALL, "widths": [8, 16]}))
    mismatched = Checkpoint("car", ckpt.model_config, ckpt.normalization, other.state_dict())
    save_checkpoint(mismatched, tmp_path / "w.pt")
    with pytest.raises(CheckpointError, match="do not fit"):
        build_model(load_checkpoint(tmp_path / "w.pt"))
    with pytest.raises(CheckpointError, match="not found"):
        FlowSampler(checkpoint=tmp_path / "absent.pt")


# --- policy and sampler ---------------------------------------------------------------------------
def _obs(B: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(B)
    return {"local_map": (rng.random((B, 20, 20)) < 0.3).astype(np.float32),
            "robot_obs": np.c_[rng.uniform(0, 3, B), rng.uniform(0, 1, B), rng.uniform(-0.4, 0.4, B)],
            "prev_action": rng.normal(size=(B, 2)), "rel_goal": rng.normal(size=(B, 2)) * 5}


def test_backends_agree(trained):
    ckpt = trained[0]
    obs = _obs(7)
    noise = np.random.default_rng(2).standard_normal((7, 64, 2))
    ref = FlowPolicy.from_checkpoint(ckpt, backend="torch").predict_action(obs, noise=noise)
    backends = ["torchscript"]
    if all(importlib.util.find_spec(m) for m in ("onnx", "onnxruntime")):
        backends.append("onnxruntime")
    for b in backends + ["auto"]:
        out = FlowPolicy.from_checkpoint(ckpt, backend=b).predict_action(obs, noise=noise)
        np.testing.assert_allclose(out, ref, atol=1e-3, rtol=1e-4)
    with pytest.raises(ValueError, match="unknown backend"):
        FlowPolicy.from_checkpoint(ckpt, backend="tensorrt")


def test_sampler_shapes_bounds_and_seeding(trained):
    problem = validation_problems(["ValLarge"])["ValLarge"]
    policy = FlowPolicy.from_checkpoint(trained[0], backend="torch")
    sampler = FlowSampler(policy)
    K = 9
    rng = np.random.default_rng(0)
    states = problem.sample_states(rng, K)
    targets = problem.sample_positions(rng, K)
    prev = rng.uniform(problem.action_low, problem.action_high, (K, 2))
    a = sampler.sample(problem, states, targets, rng=np.random.default_rng(5), prev_actions=prev)
    assert a.shape == (K, 64, 2) and np.isfinite(a).all()
    assert (a >= problem.action_low).all() and (a <= problem.action_high).all()
    b = sampler.sample(problem, states, targets, rng=np.random.default_rng(5), prev_actions=prev)
    np.testing.assert_array_equal(a, b)
    c = sampler.sample(problem, states, targets, rng=np.random.default_rng(5))
    d = sampler.sample(problem, states, targets, rng=np.random.default_rng(5), prev_actions=np.zeros((K, 2)))
    assert c.shape == (K, 64, 2)
    np.testing.assert_array_equal(c, d)  # no previous actions and no tree: zeros, as at the root
    with pytest.raises(TypeError):
        sampler.sample(problem, states, targets, np.random.default_rng(5))  # rng is keyword-only
    one = sampler.sample(problem, problem.start[None], problem.goal, rng=np.random.default_rng(1))
    assert one.shape == (1, 64, 2)
    obs = sampler.observations(problem, states, targets, prev)
    np.testing.assert_allclose(obs["rel_goal"], CAR.relative_goal(states, targets))
    np.testing.assert_array_equal(obs["robot_obs"], states[:, 3:6])
    with pytest.raises(CheckpointError, match="trained for robot"):
        FlowSampler(sampler.policy, robot="ant")


def test_sampler_closed_loop_matches_policy_calls(trained):
    """execute_steps=8 re-plans from the propagated state; full targets and tree contexts work."""
    problem = validation_problems(["ValSmall"])["ValSmall"]
    policy = FlowPolicy.from_checkpoint(trained[0], backend="torch")
    closed = FlowSampler(policy, goal_bias=1.0, execute_steps=8, edge_steps=16)
    start = np.repeat(problem.start[None], 2, 0)
    targets = problem.sample_states(np.random.default_rng(0), 2)  # full states: positions are used
    a = closed.sample(problem, start, targets, rng=np.random.default_rng(3))
    assert a.shape == (2, 16, 2)
    rng = np.random.default_rng(3)
    rng.random(2)  # the goal-bias draw
    goal = np.repeat(problem.goal[None], 2, 0)
    first = policy.predict_action(closed.observations(problem, start, goal), rng=rng)[:, :8]
    mid = problem.propagate(start, first)[:, -1]
    second = policy.predict_action(closed.observations(problem, mid, goal, first[:, -1]), rng=rng)[:, :8]
    np.testing.assert_allclose(a, np.concatenate([first, second], 1), atol=1e-6)

    from planners.tree import Tree

    tree = Tree(problem.start, 2)
    tree.add(problem.start, 0, np.array([[1.0, 0.5], [2.0, -0.5]]), None, 1.0)
    tree.add(problem.start, 1, np.zeros((0, 2)), None, 1.0)  # an empty edge: no last action

    class Context:
        nodes = np.array([0, 1, 2])
    Context.tree = tree

    open_loop = FlowSampler(policy, goal_bias=0.0, execute_steps=64)
    s3 = np.repeat(problem.start[None], 3, 0)
    with_ctx = open_loop.sample(problem, s3, problem.goal, rng=np.random.default_rng(4), context=Context())
    explicit = open_loop.sample(problem, s3, problem.goal, rng=np.random.default_rng(4),
                                prev_actions=np.array([[0, 0], [2.0, -0.5], [0, 0]]))
    np.testing.assert_array_equal(with_ctx, explicit)
    with pytest.raises(ValueError, match="execute_steps"):
        FlowSampler(policy, execute_steps=7)


def _closed_loop(trained, n: int, goal_bias: float):
    """ValSmall, the trained policy, ``n`` random states and targets, and a closed-loop sampler
    (8 actions per call, 24 per edge)."""
    problem = validation_problems(["ValSmall"])["ValSmall"]
    policy = FlowPolicy.from_checkpoint(trained[0], backend="torch")
    rng = np.random.default_rng(0)
    states = problem.sample_states(rng, n)
    targets = problem.sample_positions(rng, n)
    return problem, policy, states, targets, FlowSampler(policy, goal_bias=goal_bias, execute_steps=8,
                                                         edge_steps=24)


def test_sample_edges_hands_over_the_simulated_states(trained):
    """A closed-loop edge is simulated chunk by chunk anyway: ``sample_edges`` gives the same
    actions as ``sample`` for the same draws, and states exactly equal to propagating them (the
    tree uses these instead of simulating the edge again); an open-loop edge has none."""
    problem, policy, states, targets, closed = _closed_loop(trained, 5, goal_bias=0.5)
    edges = closed.sample_edges(problem, states, targets, rng=np.random.default_rng(7))
    actions = closed.sample(problem, states, targets, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(edges.actions, actions)
    assert edges.lengths is None and edges.states.shape == (5, 25, problem.state_dim)
    np.testing.assert_array_equal(edges.states, problem.propagate(states, actions))
    open_loop = FlowSampler(policy, execute_steps=64).sample_edges(problem, states, targets,
                                                                    rng=np.random.default_rng(7))
    assert open_loop.states is None and open_loop.actions.shape == (5, 64, 2)


def test_action_offset_is_added_to_every_executed_action_and_the_loop_replans(trained):
    """``sample_edges(action_offset=...)``: the first chunk is the policy's actions plus each
    row's offset, clipped to the bounds (the same draws as without it); the states are exactly
    the offset actions propagated, so later chunks re-plan from where the offset took the robot;
    a non-finite offset is refused."""
    problem, _, states, targets, closed = _closed_loop(trained, 4, goal_bias=0.0)
    rng = np.random.default_rng(0)
    plain = closed.sample_edges(problem, states, targets, rng=np.random.default_rng(3))
    offset = np.array([[0.0, 0.0], [1.0, 0.0], [25.0, -0.5], [-1.0, 0.2]])
    shifted = closed.sample_edges(problem, states, targets, rng=np.random.default_rng(3),
                                  action_offset=offset)
    np.testing.assert_allclose(shifted.actions[:, :8], np.clip(plain.actions[:, :8] + offset[:, None],
                                                                problem.action_low, problem.action_high))
    np.testing.assert_array_equal(shifted.actions[0], plain.actions[0])     # a zero offset: the policy
    assert (shifted.actions[2, :, 0] == problem.action_high[0]).all()       # clipped at the bound
    np.testing.assert_array_equal(shifted.states, problem.propagate(states, shifted.actions))
    assert not np.allclose(shifted.actions[1, 8:], plain.actions[1, 8:] + offset[1])  # re-planned
    with pytest.raises(ValueError, match="action_offset"):
        closed.sample_edges(problem, states, targets, rng=rng, action_offset=[np.nan, 0.0])


def test_shipped_checkpoint_loads_and_samples():
    from planners.learning.sampler import default_checkpoint

    try:
        path = default_checkpoint("car")
    except CheckpointError:
        pytest.skip("no shipped car checkpoint in this checkout")
    ckpt = load_checkpoint(path, robot="car")
    assert ckpt.dataset_id == "ditree/carmaze-generated-expert-v0"  # docs/procedural.md, item 5
    assert ckpt.model_config.horizon == 64 and path.stat().st_size < 10e6
    problem = validation_problems(["ValSmall"])["ValSmall"]
    sampler = FlowSampler(checkpoint=path)
    a = sampler.sample(problem, problem.start[None].repeat(4, 0), problem.goal, rng=np.random.default_rng(0))
    assert a.shape == (4, 64, 2) and np.isfinite(a).all()
    with pytest.raises(CheckpointError, match="no trained policy ships"):
        default_checkpoint("rover")
