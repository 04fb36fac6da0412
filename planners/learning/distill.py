"""Distil a flow-matching policy into a compact one-step network (:class:`OneStepNet`).

    python -m planners.learning.distill car --out runs/distill/car_onestep.pt
        [--teacher CKPT] [--maps 120] [--train-maze 40] [--seed 100000] [--budget 1.5]
        [--minutes 10] [--force]
    python -m planners.learning.distill car --ship --force      # the shipped student

On the car, the velocity network is about 90 % of DiTree's planning time
(``python -m benchmarks.profile_ditree``). With one Euler step the flow model is a function
``x1 = x0 + v(x0, 0 | map, cond)`` of the noise and the condition; this module fits a network
twenty times cheaper to that function, on the inputs the teacher sees while it plans:

1. **Collect.** The teacher plans with DiTree on training maps only: ``--maps`` generated maps of
   every family drawn from the training seed range (batch seed ``--seed``, 100,000 and up; see
   docs/procedural.md), and ``--train-maze`` random queries on the training maze. Every network
   call's inputs (noise, map, condition) and the teacher's chunk are recorded. The validation
   and test maps are never used.
2. **Fit.** Mean squared error in normalised action space, with the first ``--head-steps``
   actions of the chunk (those the sampler executes per call) weighted ``--head-weight`` times;
   Adam with a cosine schedule for ``--minutes`` of one CPU thread, 5 % of the rows held out.
3. **Write** a checkpoint of ``architecture="one-step"`` with the teacher's normalisation and its
   exported graph, so DiTree loads it like any other (``--param ditree.checkpoint=PATH``), and
   with ``--ship`` as the robot's shipped policy.

Whether a student ships is decided on the validation scenarios and the generated validation
split (docs/planners.md records the comparison), never on the test scenarios.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from .graph import file_sha256

#: Seeds of the training range (docs/procedural.md): expert data and distillation maps.
TRAINING_SEEDS = (100_000, 2**32)


@dataclass
class Rollouts:
    """The teacher's network calls: noise ``x[N, T, m]``, maps ``[N, S, S]`` (uint8, 0/1 walls
    as -1/+1 after :func:`~planners.learning.normalization.condition_features`), conditions
    ``[N, c]`` and the teacher's chunks ``x1[N, T, m]`` (normalised)."""

    x: np.ndarray
    maps: np.ndarray
    cond: np.ndarray
    x1: np.ndarray

    def __len__(self) -> int:
        return len(self.x)


class _Recorder:
    """Wraps a velocity function and keeps what went in and came out of every call."""

    def __init__(self, velocity):
        self.velocity = velocity
        self.parts: list[tuple[np.ndarray, ...]] = []

    def __call__(self, x, t, m, c):
        v = self.velocity(x, t, m, c)
        if float(np.max(t)) == 0.0:  # the first Euler step: x is the starting noise
            self.parts.append((x.copy(), (m > 0).astype(np.uint8), c.copy(), (x + v).astype(np.float32)))
        return v

    def rollouts(self) -> Rollouts:
        if not self.parts:
            raise RuntimeError("the teacher made no network calls")
        return Rollouts(*(np.concatenate(p) for p in zip(*self.parts)))


def training_scenarios(robot: str, maps: int, train_maze: int, seed: int, workdir: Path):
    """Scenarios on training maps only: ``maps`` generated maps (batch ``seed``) and
    ``train_maze`` random queries on the training maze."""
    from ditree_envs.maze import Maze, builtin_map_path
    from ditree_envs.procedural import FAMILIES, draw_scenario, generate_batch, get_robot, write_batch
    from ditree_envs.scenarios import TRAIN_MAP, read_scenario_file

    if not TRAINING_SEEDS[0] <= seed < TRAINING_SEEDS[1]:
        raise ValueError(f"--seed {seed} is outside the training range [{TRAINING_SEEDS[0]}, 2^32) "
                         f"(docs/procedural.md): distillation must not see validation or OOD maps")
    out = workdir / "maps"
    rows = []
    if maps > 0:
        batch, rows = generate_batch(FAMILIES, maps, seed, robot=robot)
        write_batch(out, batch, rows)
    else:
        (out / "maps").mkdir(parents=True)
    model = get_robot(robot)
    train = Maze.load(builtin_map_path(TRAIN_MAP), cell_size=model.cell_size, name=TRAIN_MAP)  # the ant: 4 m
    (out / "maps" / f"{TRAIN_MAP}.csv").write_text(builtin_map_path(TRAIN_MAP).read_text())
    rng = np.random.default_rng([seed, 7])
    extra = [draw_scenario(train, model, rng, name=f"train-{k:03d}") for k in range(train_maze)]
    table = out / "scenarios.csv"
    lines = table.read_text().splitlines() if table.is_file() else [
        "scenario_name,maze_name,start_row,start_col,start_deg,goal_row,goal_col"]
    lines += [",".join(str(v) for v in r.as_csv()) for r in extra]
    table.write_text("\n".join(lines) + "\n")
    return read_scenario_file(table)


def collect(teacher: str | Path, robot: str, scenarios, budget_s: float, seed: int,
            log=print) -> Rollouts:
    """Plan every scenario with DiTree on ``teacher`` and record its network calls."""
    from benchmarks.trials import make_problem
    from planners.ditree import DiTree

    # the teacher proposes every row (no uniform rows: their states are not the policy's) with
    # the batch it was measured with when the student was first distilled
    planner = DiTree(checkpoint=str(teacher), proposal="policy", batch_size=8)
    recorder = None
    t0 = time.perf_counter()
    solved = 0
    for k, sc in enumerate(scenarios):
        problem = make_problem(robot, sc, seed=seed + k)
        planner.prepare(problem)
        if recorder is None:
            policy = planner.policy(robot)
            recorder = policy._velocity = _Recorder(policy._velocity)
        solved += bool(planner.plan(problem, budget_s, seed + k).success)
        if (k + 1) % 20 == 0 or k + 1 == len(scenarios):
            n = sum(len(p[0]) for p in recorder.parts)
            log(f"  collected {k + 1}/{len(scenarios)} scenarios ({solved} solved), {n} rows, "
                f"{time.perf_counter() - t0:.0f} s")
    return recorder.rollouts()


def student_config(teacher_cfg, **overrides):
    """The one-step network for a teacher: its shapes, a quarter of its map encoder."""
    from .config import ModelConfig

    d = teacher_cfg.to_dict()
    d.update(architecture="one-step", map_channels=[8, 16, 16], embed_dim=64, groups=4,
             student_hidden=256, student_layers=2)
    d.update(overrides)
    return ModelConfig.from_dict(d)


def fit(data: Rollouts, cfg, minutes: float, head_steps: int, head_weight: float, seed: int = 0,
        batch: int = 512, lr: float = 2e-3, max_steps: int | None = None, log=print):
    """Fit a :class:`OneStepNet` of ``cfg`` to ``data`` for ``minutes`` (or ``max_steps``
    optimiser steps, whichever comes first); returns (model, record)."""
    import torch

    from .model import OneStepNet, parameter_count

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    n = len(data)
    order = rng.permutation(n)
    held = order[:max(1, n // 20)]
    train = order[len(held):]
    tensors = [torch.from_numpy(np.ascontiguousarray(a)) for a in (data.x, data.maps, data.cond, data.x1)]
    weight = torch.ones(cfg.horizon, 1)
    weight[:head_steps] = head_weight
    weight = weight / weight.mean()

    def batch_of(idx):
        x, m, c, y = (t[idx] for t in tensors)
        return x, torch.zeros(len(idx)), m.float() * 2 - 1, c, y

    def loss_of(model, idx):
        x, t, m, c, y = batch_of(torch.from_numpy(idx))
        pred = x + model(x, t, m, c)
        return (((pred - y) ** 2) * weight).mean()

    model = OneStepNet(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    budget = 60.0 * minutes
    t0 = time.perf_counter()
    steps, epoch, history = 0, 0, []

    def done() -> bool:
        return time.perf_counter() - t0 >= budget or (max_steps is not None and steps >= max_steps)

    while not done():
        perm = rng.permutation(train)
        for i in range(0, len(perm) - batch + 1, batch):
            frac = min(1.0, (time.perf_counter() - t0) / budget)
            if max_steps is not None:
                frac = max(frac, steps / max_steps)
            for g in opt.param_groups:
                g["lr"] = 1e-5 + 0.5 * (lr - 1e-5) * (1 + math.cos(math.pi * frac))
            loss = loss_of(model, perm[i:i + batch])
            opt.zero_grad()
            loss.backward()
            opt.step()
            steps += 1
            if done():
                break
        epoch += 1
        with torch.no_grad():
            held_loss = float(np.mean([loss_of(model, held[j:j + 4096]).item()
                                       for j in range(0, len(held), 4096)]))
        history.append([epoch, steps, round(time.perf_counter() - t0, 1), held_loss])
        log(f"  epoch {epoch}: {steps} steps, {time.perf_counter() - t0:.0f} s, "
            f"held-out loss {held_loss:.5f}")
    record = {"kind": "distilled", "rows": int(n), "held_out_rows": int(len(held)), "steps": steps,
              "epochs": epoch, "minutes": round((time.perf_counter() - t0) / 60, 2),
              "held_out_loss": history[-1][3] if history else None, "history": history,
              "head_steps": head_steps, "head_weight": head_weight, "parameters": parameter_count(model)}
    return model.eval(), record


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("robot")
    p.add_argument("--out", help="the student checkpoint to write (.pt; the graph beside it)")
    p.add_argument("--ship", action="store_true",
                   help="write it as the robot's shipped student (planners/checkpoints/, the registry's "
                        "student_checkpoint), which DiTree and DP then plan with by default")
    p.add_argument("--teacher", default=None, help="flow checkpoint (default: the robot's shipped one)")
    p.add_argument("--maps", type=int, default=120, help="generated training maps to collect on")
    p.add_argument("--train-maze", type=int, default=40, help="random queries on the training maze")
    p.add_argument("--seed", type=int, default=100_000,
                   help="batch seed of the generated maps (training range)")
    p.add_argument("--budget", type=float, default=1.5, help="planning budget per collection query [s]")
    p.add_argument("--minutes", type=float, default=10.0, help="fitting time on one thread")
    p.add_argument("--head-steps", type=int, default=16,
                   help="leading actions weighted more (executed per call)")
    p.add_argument("--head-weight", type=float, default=4.0)
    p.add_argument("--force", action="store_true", help="overwrite --out")
    a = p.parse_args(argv)
    if a.ship == bool(a.out):
        p.error("give either --out PATH or --ship")
    if a.ship:
        from importlib import resources

        from ditree_envs.robots import get_robot

        spec = get_robot(a.robot)
        if not spec.student_checkpoint:
            p.error(f"robot {a.robot!r} names no student_checkpoint in its registry entry")
        if a.teacher:
            p.error("--ship distils the shipped flow policy; leave out --teacher")
        out = Path(str(resources.files("planners") / "checkpoints" / spec.student_checkpoint))
    else:
        out = Path(a.out)
    if out.exists() and not a.force:
        p.error(f"{out} exists; pass --force to overwrite it")
    if out.suffix != ".pt":
        p.error(f"--out must end in .pt, got {out}")
    import torch

    torch.set_num_threads(1)
    from .sampler import default_checkpoint

    teacher_path = Path(a.teacher) if a.teacher else default_checkpoint(a.robot)
    teacher = load_checkpoint(teacher_path, robot=a.robot)
    if teacher.model_config.architecture != "unet":
        raise CheckpointError(f"{teacher_path} is already a one-step network; distil a flow model")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        scenarios = training_scenarios(a.robot, a.maps, a.train_maze, a.seed, Path(tmp))
        print(f"collecting on {len(scenarios)} training queries ({a.maps} generated maps, "
              f"{a.train_maze} on the training maze), {a.budget:g} s each")
        data = collect(teacher_path, a.robot, scenarios, a.budget, a.seed)
    t_collect = time.perf_counter() - t0
    print(f"{len(data)} rows in {t_collect:.0f} s; fitting for {a.minutes:g} min")
    cfg = student_config(teacher.model_config)
    model, record = fit(data, cfg, a.minutes, a.head_steps, a.head_weight)
    record.update(teacher=teacher_path.name, teacher_sha256=file_sha256(teacher_path),
                  collect_s=round(t_collect, 1), maps=a.maps, train_maze=a.train_maze, seed=a.seed,
                  budget_s=a.budget)
    ckpt = Checkpoint(robot=a.robot, model_config=cfg, normalization=teacher.normalization,
                      state_dict=model.state_dict(), dataset_id=teacher.dataset_id,
                      training={"distillation": record, "teacher_training": teacher.training})
    save_checkpoint(ckpt, out, graph=True)
    print(f"wrote {out} and {out.with_suffix('.onnx').name} ({record['parameters']} parameters, "
          f"held-out loss {record['held_out_loss']:.5f}); total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
