"""The compiled kernels' two backends side by side: start-up in a fresh process and speed in one.

Run: ``python -m benchmarks.kernel_speed [--repeats 7]``. For each backend of
:mod:`ditree_envs.kernels` (``c``, the extension built from ``ditree_envs/_ckernels.c``, and
``numba``, the fallback) it prints

* **start-up**: fresh processes (``--repeats`` of them, the two backends alternating) that import
  numpy, select the backend (``DITREE_KERNELS``) and make one car rollout and one collision
  check, the import and first call of a benchmark trial; wall time from the first import and the
  process's CPU time, medians;
* **speed**, in this process, one thread: a car rollout of B edges of 64 steps (B = 1, 16, 64,
  1024), the exact two-disc check of those states, and the nearest-neighbour index's static
  KD-tree (build over n points, 16 nearest queries, one radius query; the numba backend's index
  uses ``scipy.spatial.cKDTree``). Medians of ``--repeats`` timings [us].

Nothing here depends on a scenario's outcome; the map is a validation maze's (ValLarge).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from functools import partial

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

_STARTUP_CHILD = r"""
import time
t0 = time.perf_counter()
import numpy as np
from ditree_envs import kernels
from ditree_envs.car import dynamics
from ditree_envs.car.robot import CAR
from ditree_envs.maze import Maze
maze = Maze.load(np.array([[1, 1, 1, 1], [1, 0, 0, 1], [1, 0, 0, 1], [1, 1, 1, 1]]))
traj = dynamics.propagate(np.zeros((1, 6)), np.zeros((1, 8, 2)))
CAR.in_collision(maze, traj)
print(kernels.BACKEND, time.perf_counter() - t0, time.process_time())
"""


def startup(backend: str) -> tuple[float, float]:
    env = {**os.environ, "DITREE_KERNELS": backend, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", _STARTUP_CHILD], capture_output=True, text=True, env=env,
                         check=True, timeout=300)
    name, wall, cpu = out.stdout.split()
    if name != backend:
        raise RuntimeError(f"asked for the {backend} kernels, the child ran {name}")
    return float(wall), float(cpu)


def _time(f, repeats: int, inner: int) -> float:
    f()
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(inner):
            f()
        runs.append((time.perf_counter() - t) / inner)
    return statistics.median(runs) * 1e6


def speed(backend: str, repeats: int) -> dict[str, float]:
    from ditree_envs import kernels
    from ditree_envs.car import dynamics
    from ditree_envs.car.robot import DISC_OFFSET, DISC_RADIUS
    from ditree_envs.collision import DiscChecker
    from ditree_envs.scenarios import get_scenario
    from planners import nn

    impl = kernels.load(backend)
    tree_class = nn.CompiledKDTree if backend == "c" else nn.ScipyKDTree
    maze = get_scenario("ValLarge", "car").maze()
    grid = DiscChecker(maze, DISC_RADIUS).kernel_args
    rng = np.random.default_rng(0)
    x0, x1, y0, y1 = maze.bounds
    out: dict[str, float] = {}
    for B in (1, 16, 64, 1024):
        states = np.column_stack([rng.uniform(x0, x1, (B, 1)), rng.uniform(y0, y1, (B, 1)),
                                  rng.uniform(-3, 3, (B, 1)), rng.uniform(0, 3, (B, 1)), np.zeros((B, 2))])
        actions = rng.uniform(-10, 10, (B, 64, 2))
        traj = np.empty((B, 65, 6))
        inner = max(1, 4096 // B)
        out[f"rollout B={B}"] = _time(partial(impl.car_propagate, states, actions, dynamics.MODEL_VECTOR, B,
                                              64, traj), repeats, inner)
        flat = np.ascontiguousarray(traj.reshape(-1, 6))
        hits = np.empty(len(flat), dtype=np.bool_)
        out[f"check B={B}"] = _time(partial(impl.heading_pair_hits, flat, 6, DISC_OFFSET, *grid, hits),
                                    repeats, inner)
    for n in (300, 3000, 30000):
        pts = rng.uniform(-10, 10, (n, 4))
        q16, q1 = rng.uniform(-10, 10, (16, 4)), rng.uniform(-10, 10, (1, 4))
        out[f"kd build n={n}"] = _time(partial(tree_class, pts), repeats, 3)
        tree = tree_class(pts)
        out[f"kd 16 nearest n={n}"] = _time(partial(tree.nearest, q16, False), repeats, 200)
        out[f"kd radius 1 n={n}"] = _time(partial(tree.within, q1, 1.0, False), repeats, 200)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    from ditree_envs import kernels

    try:
        kernels.load("c")
        backends = ["c", "numba"]
    except ImportError as exc:
        print(f"the C kernels are not built here ({exc}); numba only")
        backends = ["numba"]
    runs: dict[str, list[tuple[float, float]]] = {b: [] for b in backends}
    startup("numba")  # fills numba's on-disk cache, as a trial finds it
    for _ in range(args.repeats):
        for b in backends:
            runs[b].append(startup(b))
    print(f"start-up, fresh process (import numpy + kernels, one rollout, one check), median of "
          f"{args.repeats} [s]:")
    for b in backends:
        print(f"  {b:6} wall {statistics.median(r[0] for r in runs[b]):.3f}   CPU "
              f"{statistics.median(r[1] for r in runs[b]):.3f}")
    res = {b: speed(b, args.repeats) for b in backends}
    print(f"\nspeed in one process, 1 thread, median of {args.repeats} [us per call]:")
    tail = "   c / numba" if len(backends) == 2 else ""
    print(f"  {'':24}" + "".join(f"{b:>12}" for b in backends) + tail)
    for key in res[backends[0]]:
        vals = [res[b][key] for b in backends]
        ratio = f"   {vals[0] / vals[1]:.2f}" if len(vals) == 2 else ""
        print(f"  {key:24}" + "".join(f"{v:12.1f}" for v in vals) + ratio)
    return 0


if __name__ == "__main__":
    sys.exit(main())
