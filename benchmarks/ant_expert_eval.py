"""Evaluate the ant expert on random start/goal episodes of the training maze, with and without noise.

Episodes are those the dataset generator draws (random free start cell, random yaw, random goal
cell, shortest cell path with noisy waypoints, 1000-step limit), run to the goal (0.5 m), a wall
contact of the 1.2 m torso disc, a flip or the time limit. Prints, per noise level: success,
flip, wall-collision and timeout rates, the mean planar torso speed, the mean speed along the
cell path of the successful episodes, and the mean episode length; ``--json`` also writes them.

Usage::

    nice -n 19 python -m benchmarks.ant_expert_eval --episodes 100 --noise 0 0.2 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from ditree_envs.ant.robot import ANT  # noqa: E402
from ditree_envs.experts import ant_expert as ae  # noqa: E402
from ditree_envs.maze import Maze  # noqa: E402
from ditree_envs.scenarios import TRAIN_MAP  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=12345, help="episode seed (the tuner never used it)")
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.2], help="action noise levels")
    ap.add_argument("--map", default=TRAIN_MAP)
    ap.add_argument("--max-steps", type=int, default=1000)
    ap.add_argument("--batch-size", type=int, default=50)
    ap.add_argument("--params", type=Path, default=None, help="gait parameter file (default: shipped)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)

    maze = Maze.load(args.map, cell_size=ANT.cell_size)
    params = ae.GaitParams.load(args.params)
    results = {}
    print(f"ant expert on {args.map}: {args.episodes} episodes per noise level, seed {args.seed}, "
          f"limit {args.max_steps} steps")
    print(f"{'noise':>5}  {'success':>7}  {'flip':>5}  {'wall':>5}  {'timeout':>7}  {'speed':>6}  "
          f"{'path v':>6}  {'length':>6}  {'to goal':>7}  {'cpu s':>6}")
    for noise in args.noise:
        cfg = ae.AntExpertConfig(action_noise=noise)
        t0 = time.process_time()
        rep = ae.evaluate(maze, args.episodes, args.seed, params, cfg, args.max_steps, args.batch_size)
        cpu = time.process_time() - t0
        d = rep.as_dict()
        d["cpu_s"] = cpu
        results[str(noise)] = d
        print(f"{noise:5.2f}  {d['success_rate']:7.3f}  {d['flip_rate']:5.3f}  {d['collision_rate']:5.3f}  "
              f"{d['timeout_rate']:7.3f}  {d['mean_planar_speed']:6.2f}  {d['mean_path_speed']:6.2f}  "
              f"{d['mean_episode_steps']:6.0f}  {d['mean_success_steps']:7.0f}  {cpu:6.1f}", flush=True)
    print("speed: mean planar torso speed over all steps [m/s]; path v: cell-path length / time of the "
          "successes [m/s]; length: mean steps per episode; to goal: mean steps of the successes")
    if args.json is not None:
        args.json.write_text(json.dumps({"map": args.map, "episodes": args.episodes, "seed": args.seed,
                                         "max_steps": args.max_steps, "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
