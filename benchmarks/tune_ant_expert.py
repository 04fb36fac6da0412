"""Re-tune the ant expert's gait parameters with CMA-ES on MuJoCo rollouts in the training maze.

Every generation draws a fresh set of random start/goal episodes on the training maze (cell
paths of 2 to ``--max-path-cells`` cells); all candidates of the generation run on the same
episodes (same starts, goals, waypoint noise and action noise: common random numbers), in one
lock-step batch. Most episodes carry the dataset's action noise, the rest none. An episode costs

* success: ``0.5 * steps / max_steps`` (faster is better),
* otherwise: ``1 + remaining / initial`` path length (so progress counts), ``+ flip_penalty``
  more when it ended upside down and ``+ 1`` when it hit a wall,

and a candidate's fitness is the mean cost. The search runs in normalised coordinates around the
starting point (``x = x0 + scale * z``) and decodes into the parameter bounds below. At the end
the distribution mean and the best candidate seen are both evaluated on held-out episodes and the
better one is written, with the run's settings and figures, to the JSON file.

Usage. The shipped file came from two rounds with the wall term off (``wall_gain`` 0, frozen),
then ``wall_gain`` / ``wall_margin`` picked by evaluation (docs/ant_expert.md); frozen
parameters are left out of the search space, so these commands repeat those rounds::

    nice -n 19 python -m benchmarks.tune_ant_expert --seed 0 --generations 30 \\
        --freeze wall_gain wall_margin --out r1.json
    nice -n 19 python -m benchmarks.tune_ant_expert --seed 1 --generations 20 --sigma 0.3 \\
        --noisy 10 --max-steps 700 --max-path-cells 10 --freeze wall_gain wall_margin \\
        --init r1.json --out r2.json

A further round from the shipped file tunes all sixteen parameters::

    nice -n 19 python -m benchmarks.tune_ant_expert --seed 2 --sigma 0.3 --noisy 10 \\
        --max-steps 700 --max-path-cells 10 --init ditree_envs/assets/ant_expert_params.json \\
        --out ditree_envs/assets/ant_expert_params.json

Runs on one thread (``OMP_NUM_THREADS=1`` is set); round 1 took 7 CPU-minutes here, round 2 about 6.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from ditree_envs.ant.robot import ANT  # noqa: E402
from ditree_envs.experts import ant_expert as ae  # noqa: E402
from ditree_envs.maze import Maze  # noqa: E402
from ditree_envs.scenarios import TRAIN_MAP  # noqa: E402

#: name -> (scale of one normalised unit, lower bound, upper bound)
SEARCH = {
    "freq": (0.3, 1.0, 4.0),
    "hip_amp": (0.1, 0.1, 1.2),
    "lift": (0.1, 0.1, 1.0),
    "ank0": (0.08, np.radians(30.0), np.radians(70.0)),
    "kp": (0.4, 0.5, 5.0),
    "kd": (0.04, 0.0, 0.5),
    "delta": (0.3, -np.pi, 2.0 * np.pi),
    "pair_phase": (0.3, 0.0, 2.0 * np.pi),
    "radial_gain": (0.1, -0.6, 0.6),
    "turn_gain": (0.1, -1.0, 1.0),
    "smoothing": (0.05, 0.03, 1.0),
    "tilt_low": (0.1, 0.0, 0.9),
    "lookahead": (0.3, 0.3, 4.0),
    "drift_gain": (0.15, 0.0, 2.0),
    "wall_gain": (0.3, 0.0, 4.0),
    "wall_margin": (0.1, 0.1, 0.8),
}


def decode(x0: np.ndarray, z: np.ndarray, frozen: frozenset[str] = frozenset()) -> ae.GaitParams:
    """Parameters at normalised point ``z`` (one entry per parameter not in ``frozen``) around
    ``x0``; frozen ones stay at ``x0`` and are not part of the search space at all."""
    names = ae.GaitParams.names()
    free = [i for i, n in enumerate(names) if n not in frozen]
    x = np.array(x0, dtype=np.float64)
    x[free] += np.array([SEARCH[names[i]][0] for i in free]) * np.asarray(z)
    lo = np.array([SEARCH[n][1] for n in names])
    hi = np.array([SEARCH[n][2] for n in names])
    return ae.GaitParams.from_vector(np.clip(x, lo, hi))


def episode_costs(maze: Maze, episodes: list[ae.AntEpisode], max_steps: int,
                  flip_penalty: float) -> np.ndarray:
    """The per-episode cost of the module docstring."""
    costs = np.empty(len(episodes))
    for i, ep in enumerate(episodes):
        if ep.outcome == "success":
            costs[i] = 0.5 * ep.steps / max_steps
            continue
        dist = maze.cell_distances(ep.plan.goal_cell)
        xy = ep.states[-1, :2]
        if not np.isfinite(xy).all():
            xy = ep.states[-2, :2]
        r, c = maze.world_to_cell(xy)
        cells = dist[r, c] if maze.cell_free((r, c)) else len(ep.plan.path_cells)
        remaining = ANT.cell_size * min(cells, len(ep.plan.path_cells)) + (
            np.hypot(*(xy - ep.goal)) if cells == 0 else 0.0)
        initial = ANT.cell_size * (len(ep.plan.path_cells) - 1)
        costs[i] = 1.0 + remaining / max(initial, 1e-9)
        costs[i] += flip_penalty if ep.outcome == "flip" else (1.0 if ep.outcome == "collision" else 0.0)
    return costs


def run_set(maze: Maze, candidates: list[ae.GaitParams], seed: int, n_episodes: int, noisy: int,
            noise: float, max_steps: int, max_path_cells: int, flip_penalty: float
            ) -> tuple[np.ndarray, list[ae.AntReport]]:
    """Fitness and reports of every candidate on the same ``n_episodes`` (``noisy`` of them noisy)."""
    plans, params = [], []
    for cand in candidates:
        for k in range(n_episodes):
            cfg = ae.AntExpertConfig(action_noise=noise if k < noisy else 0.0, min_path_cells=2,
                                     max_path_cells=max_path_cells)
            plans.append(ae.plan_episode(maze, cfg, seed, k, max_steps))
            params.append(cand)
    cfg = ae.AntExpertConfig(action_noise=noise)   # noise is already in the plans
    episodes = ae.rollout(maze, plans, params, cfg, max_steps)
    costs = episode_costs(maze, episodes, max_steps, flip_penalty).reshape(len(candidates), n_episodes)
    reports = []
    for i in range(len(candidates)):
        rep = ae.AntReport()
        for ep in episodes[i * n_episodes:(i + 1) * n_episodes]:
            rep.add(ep)
        reports.append(rep)
    return costs.mean(axis=1), reports


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--generations", type=int, default=30)
    ap.add_argument("--popsize", type=int, default=16)
    ap.add_argument("--sigma", type=float, default=0.5, help="initial step size (normalised units)")
    ap.add_argument("--episodes", type=int, default=12, help="episodes per candidate and generation")
    ap.add_argument("--noisy", type=int, default=8, help="of which with action noise")
    ap.add_argument("--noise", type=float, default=0.2, help="action noise std of the noisy episodes")
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--max-path-cells", type=int, default=8)
    ap.add_argument("--flip-penalty", type=float, default=3.0)
    ap.add_argument("--holdout", type=int, default=48, help="held-out episodes for the final choice")
    ap.add_argument("--freeze", nargs="*", default=[], choices=ae.GaitParams.names(), metavar="NAME",
                    help="parameters held at their starting values")
    ap.add_argument("--init", type=Path, default=None,
                    help="start from this parameter file (default: the GaitParams defaults)")
    ap.add_argument("--out", type=Path, default=Path("ditree_envs/assets/ant_expert_params.json"))
    args = ap.parse_args(argv)
    import cma

    maze = Maze.load(TRAIN_MAP, cell_size=ANT.cell_size)
    x0 = (ae.GaitParams.load(args.init) if args.init else ae.GaitParams()).vector()
    frozen = frozenset(args.freeze)
    dim = len(x0) - len(frozen)
    es = cma.CMAEvolutionStrategy(np.zeros(dim), args.sigma,
                                  {"popsize": args.popsize, "seed": args.seed + 1, "verbose": -9})
    t0 = time.process_time()
    w0 = time.perf_counter()
    best = (np.inf, np.zeros(dim))
    common = (args.episodes, args.noisy, args.noise, args.max_steps, args.max_path_cells, args.flip_penalty)
    for gen in range(args.generations):
        zs = es.ask()
        fit, reports = run_set(maze, [decode(x0, z, frozen) for z in zs], 1000 * args.seed + gen, *common)
        es.tell(zs, fit.tolist())
        i = int(np.argmin(fit))
        if fit[i] < best[0]:
            best = (float(fit[i]), np.array(zs[i]))
        r = reports[i].as_dict()
        print(f"gen {gen:3d}  best {fit[i]:.3f}  median {np.median(fit):.3f}  (best: success "
              f"{r['success_rate']:.2f}, flip {r['flip_rate']:.2f}, wall {r['collision_rate']:.2f}, "
              f"{r['mean_path_speed']:.2f} m/s)  sigma {es.sigma:.3f}  cpu {time.process_time() - t0:.0f} s",
              flush=True)
    choices = {"mean": np.array(es.result.xfavorite), "best": best[1]}
    scored = {}
    for name, z in choices.items():
        fit, reports = run_set(maze, [decode(x0, z, frozen)], 10**6 + args.seed, args.holdout,
                               args.holdout * args.noisy // args.episodes, *common[2:])
        scored[name] = (float(fit[0]), reports[0])
        print(f"held out ({name}): fitness {fit[0]:.3f}; {reports[0].summary()}", flush=True)
    pick = min(scored, key=lambda k: scored[k][0])
    params = decode(x0, choices[pick], frozen)
    cpu = time.process_time() - t0
    out = {
        "params": asdict(params),
        "tuning": {
            "script": "benchmarks/tune_ant_expert.py", "argv": sys.argv[1:] if argv is None else argv,
            "seed": args.seed, "generations": args.generations, "popsize": args.popsize,
            "episodes_per_candidate": args.episodes, "noisy_episodes": args.noisy, "noise": args.noise,
            "max_steps": args.max_steps, "max_path_cells": args.max_path_cells,
            "flip_penalty": args.flip_penalty, "frozen": sorted(frozen), "picked": pick,
            "heldout_fitness": scored[pick][0], "heldout_report": scored[pick][1].as_dict(),
            "cpu_s": round(cpu, 1), "wall_s": round(time.perf_counter() - w0, 1),
        },
    }
    if args.init is not None:   # keep the history: the round this one started from
        out["tuning"]["init_file"] = str(args.init)
        out["tuning"]["init_tuning"] = json.loads(args.init.read_text()).get("tuning")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out} ({pick}); cpu {cpu:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
