"""Latency of one flow-policy call per inference backend, on one CPU thread.

    python -m benchmarks.policy_latency [--robot car|ant] [--checkpoint PATH ...] [--repeats N]
        [--backends graph torch torchscript onnxruntime]

Times ``FlowPolicy.predict_action`` end to end (features, network, un-normalisation, clipping)
at batch 1, 8 and 64 for each backend (the exported graph, torch eager, TorchScript and ONNX
Runtime over an in-memory export), and prints the median milliseconds per call and per chunk,
for each checkpoint given (several compare in one run, e.g. a flow model and its one-step
student). Uses the robot's shipped checkpoint when none is given, else a randomly initialised
network of the robot's default size (the cost does not depend on the weights).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from ditree_envs.robots import robot_names

BATCHES = (1, 8, 64)


def _policy(checkpoint: str | None, backend: str, robot: str = "car"):
    from planners.learning.checkpoint import CheckpointError
    from planners.learning.features import robot_features
    from planners.learning.model import FlowNet
    from planners.learning.policy import FlowPolicy, Normalization
    from planners.learning.sampler import default_checkpoint

    try:
        path = checkpoint or default_checkpoint(robot)
        return FlowPolicy.from_checkpoint(path, robot=robot, backend=backend), str(path)
    except CheckpointError:
        if checkpoint:
            raise
    f = robot_features(robot)
    cfg = f.model_config()
    m = cfg.action_dim
    norm = Normalization(np.zeros(m), np.ones(m), np.zeros(f.obs_dim), np.ones(f.obs_dim), -np.ones(m),
                         np.ones(m), f.lateral_action, f.lateral_obs, f.goal_scales)
    return FlowPolicy(FlowNet(cfg), norm, robot, backend=backend), "random weights"


def _observation(policy, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    n, m, k = policy.cfg.map_size, policy.cfg.action_dim, len(policy.norm.robot_obs_mean)
    return {"local_map": (rng.random((batch, n, n)) < 0.3).astype(np.float32),
            "robot_obs": rng.normal(size=(batch, k)), "prev_action": rng.normal(size=(batch, m)),
            "rel_goal": rng.normal(size=(batch, 2)) * 5}


def measure(policy, batch: int, repeats: int) -> float:
    """Median seconds per ``predict_action`` call at ``batch``."""
    rng = np.random.default_rng(0)
    obs = _observation(policy, batch, rng)
    for _ in range(5):
        policy.predict_action(obs, rng=rng)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        policy.predict_action(obs, rng=rng)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="car", choices=robot_names())
    p.add_argument("--checkpoint", action="append", default=None,
                   help="checkpoint(s) to time (repeatable; default: the robot's shipped one)")
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--backends", nargs="+", default=["graph", "torch", "torchscript", "onnxruntime"])
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 thread; median of {args.repeats} calls")
    header = "backend      " + "".join(f"  B={b:<3} ms/call  ms/chunk" for b in BATCHES)
    for checkpoint in args.checkpoint or [None]:
        rows, policy = [], None
        for backend in args.backends:
            try:
                policy, source = _policy(checkpoint, backend, args.robot)
            except ImportError as e:
                print(f"{backend}: skipped ({e})")
                continue
            cells = []
            for b in BATCHES:
                t = measure(policy, b, args.repeats if b < 64 else max(20, args.repeats // 4))
                cells.append(f"  {t * 1e3:>8.3f}   {t * 1e3 / b:>8.3f}")
            rows.append(f"{backend:<13}" + "".join(cells))
        if policy is None:
            continue
        print(f"policy: {source}, {policy.cfg.architecture} network, chunk {policy.horizon} x "
              f"{policy.cfg.action_dim}, {policy.euler_steps} Euler step(s)")
        print(header)
        for r in rows:
            print(r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
