"""Checked state-steps per second of the batched car propagation (dynamics + exact collision).

Run: ``python -m benchmarks.propagation_speed [--repeats 7]``. Prints, for B = 1, 64 and 1024
edges of 64 steps on the Warehouse map, the median over repeats of the time per call and the
throughput in state-steps per second, with every state checked for collision. One thread.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from ditree_envs.car import dynamics  # noqa: E402
from ditree_envs.car.robot import CAR  # noqa: E402
from ditree_envs.scenarios import get_scenario  # noqa: E402


def measure(batch: int, steps: int, repeats: int, maze, rng) -> tuple[float, float, float]:
    """(median seconds per call, propagate-only state-steps/s, checked state-steps/s)."""
    free = maze.free_cells()
    cells = free[rng.integers(len(free), size=batch)]
    xy = maze.cell_to_world(cells)
    states = np.column_stack([xy, rng.uniform(-np.pi, np.pi, batch), rng.uniform(0, 3, batch),
                              np.zeros(batch), np.zeros(batch)])
    actions = rng.uniform(CAR.action_low, CAR.action_high, (batch, steps, 2))
    n_calls = max(1, 20000 // (batch * steps))
    prop, full = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n_calls):
            traj = dynamics.propagate(states, actions)
        t1 = time.perf_counter()
        for _ in range(n_calls):
            traj = dynamics.propagate(states, actions)
            CAR.in_collision(maze, traj[:, 1:])
        t2 = time.perf_counter()
        prop.append((t1 - t0) / n_calls)
        full.append((t2 - t1) / n_calls)
    n = batch * steps
    return float(np.median(full)), n / float(np.median(prop)), n / float(np.median(full))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=64)
    args = ap.parse_args(argv)
    maze = get_scenario("Warehouse1").maze()
    rng = np.random.default_rng(0)
    print(f"car propagation, {args.steps}-step edges, exact two-disc collision check at every step, "
          f"1 thread, median of {args.repeats}")
    print(f"{'B':>6} {'ms/call':>10} {'propagate only [steps/s]':>26} {'checked [state-steps/s]':>25}")
    for b in (1, 64, 1024):
        sec, p, f = measure(b, args.steps, args.repeats, maze, rng)
        print(f"{b:>6} {sec * 1e3:>10.3f} {p:>26,.0f} {f:>25,.0f}")


if __name__ == "__main__":
    main()
