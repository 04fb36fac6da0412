"""Ant state-steps per second (single and batched propagation) and the cost of a state restore.

Run: ``python -m benchmarks.ant_speed [--repeats 3] [--steps 64]``. One env step is 5 MuJoCo
steps (0.05 s). Prints, for B = 1, 16 and 64 edges of ``--steps`` steps from random free cells
with random actions:

* ``AntRobot.propagate`` (``mujoco.rollout`` on the calling thread) against the same
  trajectories stepped by a Python loop of ``mj_step`` calls, on the open-floor model that
  planners use and on the maze-world model (walls simulated) of a small and a large map;
* the env's ``step`` through ``gym.make``;
* the restore costs: ``env.set_state(env.get_state())`` (``mj_setState`` + ``mj_forward``),
  bare ``mj_setState``/``mj_getState``, and a 29-D planner-state restore.

Everything runs on one thread; the figures are medians over ``--repeats``.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import ditree_envs  # noqa: E402,F401  (registers the ids)
from ditree_envs.ant.robot import ANT, FRAME_SKIP, NQ, AntRobot  # noqa: E402
from ditree_envs.scenarios import get_scenario  # noqa: E402


def _starts(maze, batch: int, rng) -> np.ndarray:
    free = maze.free_cells()
    xy = maze.cell_to_world(free[rng.integers(len(free), size=batch)])
    return np.stack([ANT.start_state(p) for p in xy])


def loop_propagate(model, data, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The reference Python loop: one ``mj_step(model, data, 5)`` call per env step."""
    B, T, _ = actions.shape
    out = np.empty((B, T + 1, states.shape[1]))
    out[:, 0] = states
    for b in range(B):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = states[b, :NQ]
        data.qvel[:] = states[b, NQ:]
        for t in range(T):
            data.ctrl[:] = actions[b, t]
            mujoco.mj_step(model, data, FRAME_SKIP)
            out[b, t + 1, :NQ] = data.qpos
            out[b, t + 1, NQ:] = data.qvel
    return out


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def propagation_table(repeats: int, steps: int, rng) -> None:
    print(f"propagation, {steps}-step edges (x{FRAME_SKIP} mj_step), 1 thread, median of {repeats}")
    print(f"{'model':<26} {'B':>4} {'rollout [steps/s]':>18} {'loop [steps/s]':>15} {'same':>5}")
    cases = [("open floor (planning)", ANT, get_scenario("Race", "ant").maze(4.0))]
    for name in ("Race", "Huge1"):
        maze = get_scenario(name, "ant").maze(4.0)
        cases.append((f"{name} walls {maze.shape[0]}x{maze.shape[1]}", AntRobot(maze), maze))
    for label, robot, maze in cases:
        data = mujoco.MjData(robot.model)
        for batch in (1, 16, 64):
            states = _starts(maze, batch, rng)
            actions = rng.uniform(-1, 1, (batch, steps, 8))
            t_roll = _median_time(lambda s=states, a=actions, r=robot: r.propagate(s, a), repeats)
            t_loop = _median_time(lambda s=states, a=actions, r=robot, d=data:
                                  loop_propagate(r.model, d, s, a), repeats)
            same = np.array_equal(robot.propagate(states, actions),
                                  loop_propagate(robot.model, data, states, actions))
            n = batch * steps
            print(f"{label:<26} {batch:>4} {n / t_roll:>18,.0f} {n / t_loop:>15,.0f} {str(same):>5}")
    states = _starts(cases[0][2], 1, rng)
    for t in (1, 2, 8):
        acts = rng.uniform(-1, 1, (1, t, 8))
        sec = _median_time(lambda a=acts: [ANT.propagate(states, a) for _ in range(50)], repeats) / 50
        print(f"short call (planner chunk): B=1, T={t}: {sec * 1e6:,.0f} us per propagate call")


def env_and_restore(repeats: int, rng) -> None:
    env = gym.make("AntMaze-Race-v0")
    env.reset(seed=0)
    u = env.unwrapped
    # gentle random torques: full-range ones flip the ant within a few seconds and end the episode
    actions = rng.uniform(-0.3, 0.3, (200, 8)).astype(np.float32)

    def run_env():
        env.reset(seed=0)
        for a in actions:
            if env.step(a)[2]:
                env.reset(seed=0)
    sec = _median_time(run_env, repeats)
    t_reset = _median_time(lambda: [env.reset(seed=0) for _ in range(50)], repeats) / 50
    print(f"env.step through gym.make (Race, walls simulated): {len(actions) / sec:,.0f} steps/s; "
          f"env.reset {t_reset * 1e3:.2f} ms")

    env.reset(seed=0)
    for a in actions[:10]:
        env.step(a)
    saved = u.get_state()
    n = 2000
    t_env = _median_time(lambda: [u.set_state(saved) for _ in range(n)], repeats) / n
    buf = np.empty_like(saved)
    sig = mujoco.mjtState.mjSTATE_INTEGRATION
    t_set = _median_time(lambda: [mujoco.mj_setState(u.model, u.data, saved, sig) for _ in range(n)],
                         repeats) / n
    t_get = _median_time(lambda: [mujoco.mj_getState(u.model, u.data, buf, sig) for _ in range(n)],
                         repeats) / n
    s29 = u.robot_state()
    t_29 = _median_time(lambda: [u.set_state(s29) for _ in range(n)], repeats) / n
    print(f"restore: env.set_state(get_state()) {t_env * 1e6:.1f} us (mj_setState + mj_forward); "
          f"bare mj_setState {t_set * 1e6:.2f} us, mj_getState {t_get * 1e6:.2f} us "
          f"({len(saved)} floats); 29-D planner state {t_29 * 1e6:.1f} us")
    env.close()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=64)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    propagation_table(args.repeats, args.steps, rng)
    env_and_restore(args.repeats, rng)


if __name__ == "__main__":
    main()
