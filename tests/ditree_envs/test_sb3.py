"""Every env passes Stable-Baselines3's env checker, and the SB3 example trains and evaluates."""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import gymnasium as gym
import pytest

import ditree_envs

pytest.importorskip("stable_baselines3")
from stable_baselines3.common.env_checker import check_env  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "sb3_ppo_carmaze.py"


def _check(env_id: str) -> None:
    env = gym.make(env_id)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # SB3's advice (flatten the map, [-1, 1] actions)
            check_env(env, warn=True, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ditree_envs.car_env_ids())
def test_car_envs_pass_the_sb3_checker(env_id):
    _check(env_id)


def test_an_ant_env_passes_the_sb3_checker():
    pytest.importorskip("mujoco")
    pytest.importorskip("gymnasium_robotics")
    _check("AntMaze-Race-v0")


@pytest.mark.parametrize("env_id", ["PointMaze-Race-v0", "PointMaze-Train-v0", "PointMaze-v0",
                                    "PointMaze-Procedural-v0"])
def test_point_envs_pass_the_sb3_checker(env_id):
    pytest.importorskip("mujoco")
    pytest.importorskip("gymnasium_robotics")
    _check(env_id)


def _example():
    spec = importlib.util.spec_from_file_location("sb3_ppo_carmaze", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_wrapped_env_passes_the_checker_too():
    ex = _example()
    for env_id in ("CarMaze-Train-v0", "CarMaze-Procedural-v0"):
        env = ex.make_env(env_id, episode_steps=100)
        check_env(env, warn=False)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (407,) and env.action_space.high.tolist() == [1.0, 1.0]


def test_sb3_ppo_smoke(tmp_path):
    """A few thousand PPO steps on the training maze, saved, reloaded and evaluated."""
    ex = _example()
    model = ex.train("CarMaze-Train-v0", 2048, seed=0, episode_steps=200, n_envs=2, out=tmp_path)
    assert (tmp_path / "model.zip").is_file()
    res = ex.evaluate(model, ["CarMaze-ValSmall-v0"], episodes=1)
    assert set(res["CarMaze-ValSmall-v0"]) == {"success_rate", "deterministic_success"}
    assert 0.0 <= res["CarMaze-ValSmall-v0"]["success_rate"] <= 1.0
