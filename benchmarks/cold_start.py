"""Policy load in a fresh process: the shipped graph (no torch) against loading the weights with torch.

    python -m benchmarks.cold_start [--robots car,ant] [--repeats 5]

Each measurement is a new Python process that imports numpy and ``ditree_envs`` first (a planner
process has them anyway), then times, with ``time.perf_counter``:

* ``load``: ``FlowSampler(robot=R)`` with the default backend, the way DiTree and DP load their
  policy (``policy_load_s`` in results.csv): import of the learning modules, the SHA-256 check of
  the weights file and the ONNX Runtime session on the shipped graph;
* ``load_torch``: the same with ``backend="onnxruntime"``, i.e. what a checkpoint without a current
  graph costs: importing torch, reading the weights and exporting the network in memory;
* ``first_call``: one batch-8 policy call after the graph load (the session's first run).

It also reports whether torch was imported in the graph case. Medians over ``--repeats`` processes
are printed; the target is a ``load`` median of at most 0.3 s for every robot.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

_CHILD = r"""
import json, sys, time
import numpy as np
import ditree_envs  # noqa: F401  (a planner process has it imported already)
robot, backend = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
from planners.learning.sampler import FlowSampler
kw = {} if backend == "auto" else {"backend": backend}
s = FlowSampler(robot=robot, **kw)
t1 = time.perf_counter()
p = s.policy
obs = {"local_map": np.zeros((8, p.cfg.map_size, p.cfg.map_size)),
       "robot_obs": np.zeros((8, len(p.norm.robot_obs_mean))), "prev_action": np.zeros((8, p.cfg.action_dim)),
       "rel_goal": np.ones((8, 2))}
p.predict_action(obs, rng=np.random.default_rng(0))
t2 = time.perf_counter()
print(json.dumps({"load": t1 - t0, "first_call": t2 - t1, "backend": p.backend,
                  "torch_imported": "torch" in sys.modules}))
"""


def measure(robot: str, backend: str) -> dict:
    env = {"OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    import os

    out = subprocess.run([sys.executable, "-c", _CHILD, robot, backend], capture_output=True, text=True,
                         env={**os.environ, **env}, timeout=300)
    if out.returncode:
        raise RuntimeError(f"{robot}/{backend}: {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="car,ant", help="comma-separated robots (default car,ant)")
    p.add_argument("--repeats", type=int, default=5, help="fresh processes per measurement (default 5)")
    args = p.parse_args(argv)
    ok = True
    print(f"{'robot':6} {'backend':12} {'load median [s]':>16} {'min':>7} {'max':>7} {'1st call [s]':>13} "
          f"torch imported")
    for robot in [r for r in args.robots.split(",") if r]:
        for backend in ("auto", "onnxruntime"):
            runs = [measure(robot, backend) for _ in range(args.repeats)]
            loads = [r["load"] for r in runs]
            med = statistics.median(loads)
            label = runs[0]["backend"] if backend == "auto" else "torch+export"
            print(f"{robot:6} {label:12} {med:16.3f} {min(loads):7.3f} {max(loads):7.3f} "
                  f"{statistics.median(r['first_call'] for r in runs):13.4f} "
                  f"{sum(r['torch_imported'] for r in runs)}/{len(runs)}")
            if backend == "auto":
                ok &= med <= 0.3 and runs[0]["backend"] == "graph"
    print("target (graph load median <= 0.3 s, no torch): " + ("met" if ok else "NOT met"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
