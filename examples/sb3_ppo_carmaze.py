"""Train Stable-Baselines3 PPO on a CarMaze env and evaluate it on other env ids.

    python examples/sb3_ppo_carmaze.py --train CarMaze-Train-v0 --steps 200000 --out runs/sb3-ppo
    python examples/sb3_ppo_carmaze.py --train CarMaze-Procedural-v0 --steps 200000
    python examples/sb3_ppo_carmaze.py --load runs/sb3-ppo/model.zip --eval validation

The ditree envs pass SB3's env checker as they are (Dict observation, the car's physical action
box). For learning, three thin wrappers make the usual RL set-up:

* :class:`FlatObservation`: one float32 vector of what DP's policy sees too: the goal in the car's
  frame (direction and two distance scales, as the flow policy's goal features), the car's
  ``(v, D, delta)`` scaled to about [-1, 1], and the 20 x 20 local map, flattened.
* ``RescaleAction`` to [-1, 1] (SB3's advice for Gaussian policies).
* :class:`GeodesicShaping`: the env's own reward (+1 goal, -1 collision, both end the episode) is
  too sparse for PPO on a maze, so a potential-based term is added: the decrease of the grid
  (breadth-first) distance from the car's cell to the goal cell, in cells, plus a success bonus
  and a collision penalty. Potential-based shaping does not change which policies are optimal.

Training episodes are cut at ``--episode-steps`` (default 600 steps = 12 s); evaluation runs the
env's own limit (3000 steps = 60 s). Evaluation reports, per env id, the success rate over
``--episodes`` stochastic rollouts (seeds 0..n-1) and whether the deterministic (mean) action
reaches the goal. ``--eval validation`` means the three validation scenarios (never the test
scenarios for choosing anything). Results: docs/rl.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import ditree_envs  # noqa: F401  (registers the env ids)
from ditree_envs.scenarios import VALIDATION_ORDER

V_SCALE = 10.0       # m/s, the car's top speed
DELTA_SCALE = 0.4    # rad, the steering limit
GOAL_SCALES = (4.0, 16.0)  # m, as the flow policy's goal features


class FlatObservation(gym.ObservationWrapper):
    """The CarMaze Dict observation as one float32 vector (goal 4, state 3, local map N*N)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        n = int(np.prod(env.observation_space["local_map"].shape))
        size = 2 + len(GOAL_SCALES) + 3 + n
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (size,), np.float32)

    def observation(self, obs: dict) -> np.ndarray:
        goal = np.asarray(obs["goal"], dtype=np.float64)
        r = float(np.hypot(*goal))
        direction = goal / r if r > 1e-9 else np.zeros(2)
        dist = [np.tanh(r / s) for s in GOAL_SCALES]
        v, d, delta = np.asarray(obs["state"], dtype=np.float64)[3:6]
        state = [v / V_SCALE, d, delta / DELTA_SCALE]
        flat = np.concatenate([direction, dist, state, np.ravel(obs["local_map"])])
        return np.clip(flat, -1.0, 1.0).astype(np.float32)


class GeodesicShaping(gym.Wrapper):
    """Adds ``progress * (cells nearer the goal) + bonus on success - penalty on collision``."""

    def __init__(self, env: gym.Env, progress: float = 1.0, bonus: float = 10.0, penalty: float = 5.0,
                 step_cost: float = 0.001):
        super().__init__(env)
        self.progress, self.bonus, self.penalty, self.step_cost = progress, bonus, penalty, step_cost
        self._dist: np.ndarray | None = None
        self._phi = 0.0

    def _potential(self) -> float:
        core = self.env.unwrapped
        r, c = core.maze.world_to_cell(core.get_state()[:2])
        d = self._dist[int(r), int(c)]
        return -float(d) if np.isfinite(d) else self._phi

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        core = self.env.unwrapped
        self._dist = core.maze.cell_distances(core.planning_problem().meta["goal_cell"])
        self._phi = 0.0
        self._phi = self._potential()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        phi = self._potential() if not info.get("collision") else self._phi
        shaped = self.progress * (phi - self._phi) - self.step_cost
        self._phi = phi
        if info.get("success"):
            shaped += self.bonus
        elif info.get("collision"):
            shaped -= self.penalty
        return obs, reward + shaped, terminated, truncated, info


def make_env(env_id: str, episode_steps: int | None = None, shaping: bool | dict = True) -> gym.Env:
    """``env_id`` wrapped for SB3: flat observation, actions in [-1, 1], shaping (a dict: the
    :class:`GeodesicShaping` arguments), time limit."""
    env = gym.make(env_id, max_episode_steps=episode_steps) if episode_steps else gym.make(env_id)
    if shaping:
        env = GeodesicShaping(env, **(shaping if isinstance(shaping, dict) else {}))
    ones = np.ones(env.action_space.shape, dtype=np.float32)
    env = gym.wrappers.RescaleAction(env, -ones, ones)
    return FlatObservation(env)


def train(env_id: str, steps: int, seed: int = 0, episode_steps: int = 600, n_envs: int = 4,
          out: Path | None = None, verbose: int = 0, minutes: float | None = None,
          shaping: dict | None = None, ent_coef: float = 0.0):
    """PPO on ``env_id`` for ``steps`` environment steps, or until ``minutes`` of wall time have
    passed (one CPU thread); returns the model (``model.num_timesteps``: the steps it took).
    ``shaping``: :class:`GeodesicShaping` arguments (None: its defaults)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    class WallClock(BaseCallback):
        def __init__(self, seconds: float):
            super().__init__()
            self.end = time.perf_counter() + seconds

        def _on_step(self) -> bool:
            return time.perf_counter() < self.end

    torch.set_num_threads(1)
    venv = make_vec_env(lambda: make_env(env_id, episode_steps, shaping or True), n_envs=n_envs, seed=seed)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=256, n_epochs=5, learning_rate=3e-4,
                gamma=0.995, gae_lambda=0.95, ent_coef=ent_coef, seed=seed, device="cpu", verbose=verbose,
                policy_kwargs=dict(net_arch=[256, 256]))
    model.learn(total_timesteps=steps, callback=WallClock(60 * minutes) if minutes else None)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        model.save(out / "model.zip")
    return model


def evaluate(model, env_ids: list[str], episodes: int = 10) -> dict[str, dict[str, float]]:
    """Per env id: success rate over ``episodes`` stochastic rollouts, deterministic success."""
    out = {}
    for env_id in env_ids:
        env = make_env(env_id, shaping=False)
        wins = []
        for k in range(episodes + 1):
            deterministic = k == episodes
            obs, _ = env.reset(seed=k)
            done, info = False, {}
            while not done:
                action, _ = model.predict(obs, deterministic=deterministic)
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            wins.append(bool(info.get("success")))
        env.close()
        out[env_id] = {"success_rate": float(np.mean(wins[:episodes])) if episodes else float("nan"),
                       "deterministic_success": float(wins[-1])}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--train", default="CarMaze-Train-v0", help="env id to train on")
    p.add_argument("--steps", type=int, default=200_000, help="environment steps of training")
    p.add_argument("--episode-steps", type=int, default=600, help="training episode length")
    p.add_argument("--minutes", type=float, default=None, help="stop training after this wall time")
    p.add_argument("--collision-penalty", type=float, default=5.0, help="shaping: extra cost of a collision")
    p.add_argument("--step-cost", type=float, default=0.001, help="shaping: cost per step")
    p.add_argument("--ent-coef", type=float, default=0.0, help="PPO's entropy bonus")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--load", type=Path, default=None, help="evaluate this saved model, no training")
    p.add_argument("--eval", default="validation",
                   help="comma-separated env ids, or 'validation' (CarMaze-ValSmall/ValLarge/ValXL)")
    p.add_argument("--episodes", type=int, default=10, help="stochastic rollouts per env id")
    p.add_argument("--out", type=Path, default=None, help="folder for model.zip and eval.json")
    args = p.parse_args(argv)
    ids = ([f"CarMaze-{n}-v0" for n in VALIDATION_ORDER] if args.eval == "validation"
           else [s for s in args.eval.split(",") if s])
    t0 = time.perf_counter()
    if args.load is not None:
        from stable_baselines3 import PPO

        model = PPO.load(args.load, device="cpu")
    else:
        shaping = {"penalty": args.collision_penalty, "step_cost": args.step_cost}
        model = train(args.train, args.steps, args.seed, args.episode_steps, out=args.out,
                      minutes=args.minutes, shaping=shaping, ent_coef=args.ent_coef)
    train_s = time.perf_counter() - t0
    result = {"train": args.train, "steps": int(model.num_timesteps), "train_wall_s": round(train_s, 1),
              "args": {k: str(v) for k, v in vars(args).items()},
              "eval": evaluate(model, ids, args.episodes)}
    text = json.dumps(result, indent=1)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "eval.json").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
