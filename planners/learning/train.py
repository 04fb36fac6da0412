"""``ditree-train``: fit the flow-matching policy to an expert Minari dataset.

    ditree-train ROBOT [--dataset ID] [--steps N] [--out DIR] [--ship]     (ROBOT: car, ant, ...)

Conditional flow matching (rectified flow: ``z_t = t a + (1 - t) eps``, target velocity
``a - eps``, MSE) with AdamW, a cosine learning-rate schedule after a linear warm-up, and EMA
weights (used for every evaluation and for the saved policy). On the CPU it runs on one thread;
a GPU is used when present.

Into ``--out`` it writes ``last.pt`` (everything needed to resume: rerunning the same command
continues from it), ``final.pt`` (the policy checkpoint of :mod:`planners.learning.checkpoint`),
``best.pt`` (the policy at the validation with the highest mean rollout success, ties going to the
smallest mean best distance to the goal), ``loss.png`` and
``log.jsonl`` (one line per validation). Validation is closed-loop: 16 policy rollouts per
validation scenario (ValSmall, ValLarge, ValXL; never the test scenarios), executing the robot's
``execute_steps`` actions per call (car 8, ant 2), goal-conditioned, scored by success, collision
and best distance to the goal. ``--ship`` also copies the best checkpoint (the final one when no
rollouts ran) into the package, ``planners/checkpoints/carmaze.pt`` or ``antmaze.pt``.

The robot decides the network's shapes and features (:mod:`planners.learning.features`): the car
64-action chunks of 2-D actions on a 20 x 20 map, the ant 16-action chunks of 8 torques on a
16 x 16 map.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ditree_envs.robots import get_robot, robot_names

from .checkpoint import Checkpoint, atomic_save, load_checkpoint, read_payload, save_checkpoint
from .data import ChunkDataset, load_minari_episodes, split_episodes
from .features import robot_features
from .graph import export_graph, graph_path
from .model import FlowNet, ModelConfig, parameter_count
from .policy import FlowPolicy, Normalization, condition_features

VALIDATION_SCENARIOS = ("ValSmall", "ValLarge", "ValXL")


@dataclass
class TrainConfig:
    """Training hyper-parameters (stored in the checkpoint's ``training`` entry)."""

    steps: int = 12000
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-5
    warmup_steps: int = 500
    ema_decay: float = 0.999
    t_zero_fraction: float = 0.25  # share of samples at t = 0, the only time a 1-step sampler queries
    mirror_p: float = 0.5
    val_fraction: float = 0.05
    checkpoint_every: int = 500
    validate_every: int = 2000
    val_rollouts: int = 16
    val_max_steps: int = 1000
    execute_steps: int = 8
    seed: int = 0
    model: dict = field(default_factory=lambda: ModelConfig().to_dict())


def lr_factor(step: int, warmup: int, total: int) -> float:
    """Linear warm-up to 1, then cosine decay to 0 at ``total``."""
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return 0.5 * (1.0 + math.cos(math.pi * progress))


class EMA:
    """Exponential moving average of a model's parameters, with the usual early warm-up."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.model = FlowNet(model.cfg).to(next(model.parameters()).device)
        self.model.load_state_dict(model.state_dict())
        self.model.eval().requires_grad_(False)
        self.updates = 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        for e, p in zip(self.model.state_dict().values(), model.state_dict().values()):
            if e.dtype.is_floating_point:
                e.mul_(d).add_(p, alpha=1 - d)
            else:
                e.copy_(p)


def flow_matching_loss(model: FlowNet, batch: tuple[np.ndarray, ...], norm: Normalization,
                       gen: torch.Generator, t_zero_fraction: float, device: torch.device) -> torch.Tensor:
    """Rectified-flow MSE on one raw batch; the features come from :func:`condition_features`."""
    local_map, robot_obs, prev_action, rel_goal, chunk = batch
    m, c = condition_features(norm, local_map, robot_obs, prev_action, rel_goal)
    a = torch.from_numpy(norm.normalize_actions(chunk))
    B = a.shape[0]
    eps = torch.randn(a.shape, generator=gen)
    t = torch.rand(B, generator=gen)
    t = torch.where(torch.rand(B, generator=gen) < t_zero_fraction, torch.zeros_like(t), t)
    z = t[:, None, None] * a + (1 - t[:, None, None]) * eps
    args = [torch.from_numpy(x).to(device) for x in (m, c)]
    v = model(z.to(device), t.to(device), *args)
    return torch.mean((v - (a - eps).to(device)) ** 2)


# --- validation rollouts -----------------------------------------------------------------------
def validation_problems(names=VALIDATION_SCENARIOS, robot: str = "car") -> dict[str, Any]:
    """A robot's validation scenarios as PlanningProblems (never the test scenarios)."""
    import gymnasium as gym

    import ditree_envs  # noqa: F401  (registers the env ids)

    out = {}
    for name in names:
        env = gym.make(get_robot(robot).env_id(name)).unwrapped
        env.reset(seed=0)
        out[name] = env.planning_problem()
    return out


def rollout(policy: FlowPolicy, problem, n: int, max_steps: int, execute: int,
            rng: np.random.Generator) -> dict[str, float]:
    """``n`` closed-loop policy rollouts from the problem's start towards its goal.

    Each call plans a chunk from the current state and executes its first ``execute`` actions;
    every step is checked for collision and goal. Returns success and collision rates, the mean
    best distance to the goal, and the mean steps to the goal over the successes (None if none).
    """
    features = robot_features(policy.robot)
    states = np.repeat(problem.start[None], n, axis=0)
    prev = np.zeros((n, problem.action_dim))
    alive = np.ones(n, bool)
    success = np.zeros(n, bool)
    collided = np.zeros(n, bool)
    best = problem.goal_distance(states)
    steps_to_goal = np.full(n, np.nan)
    for step in range(0, max_steps, execute):
        idx = np.flatnonzero(alive)
        if len(idx) == 0:
            break
        s = states[idx]
        local_map, rel_goal = features.view(problem.robot, problem.maze, s, problem.goal)
        obs = {"local_map": local_map, "robot_obs": features.robot_obs(s), "prev_action": prev[idx],
               "rel_goal": rel_goal}
        acts = policy.predict_action(obs, rng=rng)[:, :execute]
        traj = problem.propagate(s, acts)[:, 1:]
        hit = ~problem.is_valid(traj)
        goal = problem.goal_reached(traj) & ~hit
        dist = problem.goal_distance(traj)
        k = len(traj[0])
        first_hit = np.where(hit.any(1), hit.argmax(1), k)
        first_goal = np.where(goal.any(1), goal.argmax(1), k)
        end = np.minimum(first_hit, first_goal)
        upto = np.arange(k)[None, :] <= np.minimum(end, k - 1)[:, None]
        best[idx] = np.minimum(best[idx], np.where(upto, dist, np.inf).min(1))
        won = first_goal < first_hit
        lost = first_hit <= first_goal
        lost &= first_hit < k
        success[idx[won]] = True
        collided[idx[lost]] = True
        steps_to_goal[idx[won]] = step + first_goal[won] + 1
        alive[idx[won | lost]] = False
        states[idx] = traj[:, -1]
        prev[idx] = acts[:, -1]
    return {"success": float(success.mean()), "collision": float(collided.mean()),
            "best_distance": float(best.mean()),
            "steps_to_goal": float(np.nanmean(steps_to_goal)) if success.any() else None}


def validate(model: FlowNet, norm: Normalization, robot: str, problems: dict, cfg: TrainConfig,
             seed: int) -> dict[str, Any]:
    """Closed-loop rollouts of the (EMA) model on each validation problem, plus their means."""
    cpu = FlowNet(model.cfg)
    cpu.load_state_dict({k: v.cpu() for k, v in model.state_dict().items()})
    policy = FlowPolicy(cpu, norm, robot, backend="torch", num_threads=None)
    rng = np.random.default_rng(seed)
    res = {name: rollout(policy, p, cfg.val_rollouts, cfg.val_max_steps, cfg.execute_steps, rng)
           for name, p in problems.items()}
    means = {f"mean_{key}": float(np.mean([r[key] for r in res.values()]))
             for key in ("success", "collision", "best_distance")}
    return {**res, **means}


# --- the training loop -------------------------------------------------------------------------
def _val_loss(model: FlowNet, ds: ChunkDataset, norm: Normalization, cfg: TrainConfig,
              device: torch.device, n: int = 2048) -> float:
    """Flow-matching loss of a model on a fixed subsample of held-out episodes (fixed noise)."""
    rng = np.random.default_rng(12345)
    gen = torch.Generator().manual_seed(12345)
    idx = rng.choice(len(ds), size=min(n, len(ds)), replace=False)
    model.eval()
    with torch.no_grad():
        losses = [flow_matching_loss(model, ds.batch(idx[i:i + 512]), norm, gen, cfg.t_zero_fraction, device)
                  for i in range(0, len(idx), 512)]
    return float(torch.stack(losses).mean())


def plot_curves(history: dict[str, list], path: Path) -> None:
    """Training / validation loss and validation success to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    steps, loss = np.asarray(history["step"]), np.asarray(history["loss"])
    if len(loss):
        ax1.plot(steps, loss, alpha=0.25, color="C0", lw=0.8)
        w = max(1, len(loss) // 50)
        smooth = np.convolve(loss, np.ones(w) / w, mode="valid")
        ax1.plot(steps[w - 1:], smooth, color="C0", label="train (smoothed)")
    if history["val_step"]:
        ax1.plot(history["val_step"], history["val_loss"], "o-", color="C1", label="held-out episodes (EMA)")
    ax1.set_yscale("log")
    ax1.set_xlabel("step")
    ax1.set_ylabel("flow-matching MSE")
    ax1.legend()
    ax1.grid(alpha=0.3)
    if history["rollout_step"]:
        for key, style in (("mean_success", "o-"), ("mean_collision", "s--")):
            ax2.plot(history["rollout_step"], [r[key] for r in history["rollouts"]], style, label=key)
        ax2.legend()
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_xlabel("step")
    ax2.set_title("closed-loop validation rollouts (3 scenarios x 16)")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fit(train_ds: ChunkDataset, val_ds: ChunkDataset | None, cfg: TrainConfig, out: Path,
        robot: str = "car", dataset_id: str = "", problems: dict | None = None,
        progress: bool = True) -> Checkpoint:
    """Train (or resume from ``out/last.pt``) and return the final EMA policy checkpoint.

    Args:
        train_ds, val_ds: samples to fit, and held-out samples for a validation loss (or None).
        cfg: hyper-parameters; ``cfg.steps`` is the total, resumed runs included.
        out: the run folder (``last.pt``, ``final.pt``, ``loss.png``, ``log.jsonl``).
        problems: validation problems for closed-loop rollouts (None or empty: none).
    """
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    mcfg = ModelConfig.from_dict(cfg.model)
    torch.manual_seed(cfg.seed)
    model = FlowNet(mcfg).to(device)
    ema = EMA(model, cfg.ema_decay)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, cfg.warmup_steps, cfg.steps))
    body = robot_features(robot).robot_object()
    norm = train_ds.normalization(body.action_low, body.action_high, mirrored=cfg.mirror_p > 0)
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    history: dict[str, list] = {"step": [], "loss": [], "val_step": [], "val_loss": [],
                                "rollout_step": [], "rollouts": []}
    step, wall = 0, 0.0
    last = out / "last.pt"
    if last.exists():
        state = read_payload(last)
        if state.get("model_config") != mcfg.to_dict() or state.get("dataset_id") != dataset_id:
            raise SystemExit(f"{last} belongs to another run (model or dataset differs); "
                             "use another --out or delete it")
        model.load_state_dict(state["model"])
        ema.model.load_state_dict(state["ema"])
        ema.updates = state["ema_updates"]
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        norm = Normalization.from_dict(state["normalization"])
        rng.bit_generator.state = state["numpy_rng"]
        gen.set_state(state["torch_rng"])
        history, step, wall = state["history"], state["step"], state["wall_s"]
        print(f"resuming {last} at step {step}", file=sys.stderr)

    def save_state() -> None:
        atomic_save({"model": model.state_dict(), "ema": ema.model.state_dict(), "ema_updates": ema.updates,
                     "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                     "normalization": norm.to_dict(), "numpy_rng": rng.bit_generator.state,
                     "torch_rng": gen.get_state(), "history": history, "step": step, "wall_s": wall,
                     "model_config": mcfg.to_dict(), "dataset_id": dataset_id, "config": asdict(cfg)}, last)
        plot_curves(history, out / "loss.png")

    def policy_checkpoint() -> Checkpoint:
        n = max(1, len(history["loss"]) // 20)
        training = {"config": asdict(cfg), "steps": step, "wall_s": round(wall, 1), "device": str(device),
                    "final_train_loss": (float(np.mean(history["loss"][-n:])) if history["loss"]
                                         else float("nan")),
                    "final_val_loss": history["val_loss"][-1] if history["val_loss"] else None,
                    "validation": history["rollouts"][-1] if history["rollouts"] else None,
                    "validation_history": [{"step": s, **r} for s, r in zip(history["rollout_step"],
                                                                            history["rollouts"])],
                    "train_samples": len(train_ds), "train_episodes": train_ds.n_episodes,
                    "parameters": parameter_count(model), "torch": str(torch.__version__)}
        return Checkpoint(robot=robot, model_config=mcfg, normalization=norm.to_dict(),
                          state_dict={k: v.detach().cpu().clone() for k, v in ema.model.state_dict().items()},
                          dataset_id=dataset_id, training=training)

    def evaluate() -> None:
        record: dict[str, Any] = {"step": step, "wall_s": round(wall, 1)}
        if val_ds is not None:
            record["val_loss"] = _val_loss(ema.model, val_ds, norm, cfg, device)
            history["val_step"].append(step)
            history["val_loss"].append(record["val_loss"])
        if problems:
            r = validate(ema.model, norm, robot, problems, cfg, seed=cfg.seed + step)
            history["rollout_step"].append(step)
            history["rollouts"].append(r)
            record["rollouts"] = r
            score = [r["mean_success"], -r["mean_best_distance"]]  # ties: the closest approach
            if score > history.get("best_score", [-1.0, -np.inf]):  # keep the best policy
                history["best_score"] = score
                history["best_step"] = step
                save_checkpoint(policy_checkpoint(), out / "best.pt")
                record["best"] = True
        with open(out / "log.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        if progress:
            tqdm.write(json.dumps(record))

    bar = tqdm(total=cfg.steps, initial=step, disable=not progress, desc=f"train {robot}", unit="step")
    model.train()
    t0 = time.perf_counter() - wall
    while step < cfg.steps:
        idx = rng.integers(0, len(train_ds), cfg.batch_size)
        batch = train_ds.batch(idx, rng, cfg.mirror_p, norm)
        loss = flow_matching_loss(model, batch, norm, gen, cfg.t_zero_fraction, device)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        ema.update(model)
        step += 1
        wall = time.perf_counter() - t0
        history["step"].append(step)
        loss_value = loss.item()
        history["loss"].append(loss_value)
        bar.update(1)
        bar.set_postfix(loss=f"{loss_value:.4f}", lr=f"{sched.get_last_lr()[0]:.1e}")
        if cfg.validate_every and step % cfg.validate_every == 0 and step < cfg.steps:
            evaluate()
            model.train()
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            save_state()
    bar.close()
    if not history["val_step"] or history["val_step"][-1] != step:
        evaluate()
    save_state()
    ckpt = policy_checkpoint()
    save_checkpoint(ckpt, out / "final.pt", graph=True)
    if (out / "best.pt").exists():  # its graph once, at the end, not at every improvement
        export_graph(load_checkpoint(out / "best.pt"), out / "best.pt")
    return ckpt


def ship_checkpoint(src: str | Path, dst: str | Path, max_mb: float = 5.0) -> Path:
    """Copy a policy checkpoint into the package, with its exported inference graph beside it
    (``dst`` with ``.onnx``; planning loads that without torch). Above ``max_mb`` the weights are
    stored as float16 (loading casts them back to float32; the ant's 2.75 M parameters take 5.5 MB
    so), in the graph too."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve() or src.stat().st_size <= max_mb * 1e6:
        if src.resolve() != dst.resolve():
            shutil.copyfile(src, dst)
        ckpt = load_checkpoint(dst)
    else:
        ckpt = load_checkpoint(src)
        ckpt.state_dict = {k: (v.half() if v.is_floating_point() else v) for k, v in ckpt.state_dict.items()}
        ckpt.training = {**ckpt.training, "shipped_weights": "float16"}
        save_checkpoint(ckpt, dst)
    export_graph(ckpt, dst)
    return dst


def _tracked_by_git(path: Path) -> bool:
    import subprocess

    try:
        r = subprocess.run(["git", "ls-files", "--error-unmatch", path.name], cwd=path.parent,
                           capture_output=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return False
    return r.returncode == 0


def check_ship_target(dst: Path, force: bool) -> str | None:
    """Why shipping to ``dst`` must not go ahead without ``--force`` (None: it may)."""
    if force or not dst.exists():
        return None
    what = "a checkpoint tracked by git" if _tracked_by_git(dst) else "an existing checkpoint"
    return f"{dst} is {what}; shipping would overwrite it. Pass --force to replace it"


def shipped_path(robot: str) -> Path:
    """Where the checkpoint shipped inside the package lives (``planners/checkpoints/``)."""
    name = get_robot(robot).checkpoint or f"{robot}.pt"
    return Path(__file__).resolve().parent.parent / "checkpoints" / name


def trainable_robots() -> list[str]:
    """The registered robots with policy features (``ditree-train ROBOT``)."""
    return [r for r in robot_names() if get_robot(r).features]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="ditree-train", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    robots = trainable_robots()
    p.add_argument("robot", nargs="?", choices=robots,
                   help="which robot's policy to train (from the robot registry); or --robot")
    p.add_argument("--robot", dest="robot_option", metavar="NAME", choices=robots, default=None,
                   help="the robot, as an option (" + ", ".join(robots) + ")")
    p.add_argument("--dataset", default=None,
                   help="Minari dataset id (None: the robot's expert set, "
                        + ", ".join(f"{r} {get_robot(r).dataset_id}" for r in robots) + ")")
    p.add_argument("--steps", type=int, default=TrainConfig.steps, help="total optimiser steps")
    p.add_argument("--out", type=Path, default=None, help="run folder (None: runs/<robot>_train)")
    p.add_argument("--batch-size", type=int, default=TrainConfig.batch_size, help="samples per step")
    p.add_argument("--lr", type=float, default=TrainConfig.lr, help="peak learning rate (AdamW)")
    p.add_argument("--validate-every", type=int, default=TrainConfig.validate_every,
                   help="steps between closed-loop validations (0: only at the end)")
    p.add_argument("--checkpoint-every", type=int, default=TrainConfig.checkpoint_every,
                   help="steps between resumable saves of last.pt")
    p.add_argument("--seed", type=int, default=TrainConfig.seed, help="seed of data order, noise and init")
    p.add_argument("--ship", action="store_true",
                   help="copy the best checkpoint (by validation success; else the final one) "
                        "into the package (planners/checkpoints/), with its inference graph")
    p.add_argument("--ship-from", type=Path, metavar="CKPT", default=None,
                   help="no training: ship CKPT (with its inference graph) into the package; with the "
                        "shipped file itself, re-export its graph only")
    p.add_argument("--export", type=Path, metavar="CKPT", default=None,
                   help="no training: write CKPT's inference graph (CKPT with .onnx) beside it, so that "
                        "planning with it needs no torch")
    p.add_argument("--force", action="store_true", help="let --ship / --ship-from replace the "
                   "checkpoint already shipped in the package")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.robot and args.robot_option and args.robot != args.robot_option:
        p.error(f"two robots given: {args.robot} and --robot {args.robot_option}")
    args.robot = args.robot or args.robot_option
    if args.robot is None:
        p.error(f"name a robot ({', '.join(robots)})")
    dst = shipped_path(args.robot)
    if args.export is not None:
        if not args.export.is_file():
            p.exit(2, f"ditree-train: --export {args.export}: no such file\n")
        out = export_graph(load_checkpoint(args.export, robot=args.robot), args.export)
        print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)", file=sys.stderr)
        return 0
    if args.ship_from is not None:
        src = args.ship_from
        if not src.is_file():
            p.exit(2, f"ditree-train: --ship-from {src}: no such file\n")
        if src.resolve() != dst.resolve() and (why := check_ship_target(dst, args.force)):
            p.exit(2, f"ditree-train: {why}\n")
        load_checkpoint(src, robot=args.robot)  # a clear error before anything is written
        ship_checkpoint(src, dst)
        print(f"shipped: {dst} ({dst.stat().st_size / 1e6:.1f} MB) and {graph_path(dst).name} "
              f"({graph_path(dst).stat().st_size / 1e6:.1f} MB)", file=sys.stderr)
        return 0
    if args.ship and (why := check_ship_target(dst, args.force)):
        p.exit(2, f"ditree-train: {why}\n")  # before training, not after
    torch.set_num_threads(1)
    features = robot_features(args.robot)
    dataset_id = args.dataset or get_robot(args.robot).dataset_id
    if not dataset_id:
        p.exit(2, f"ditree-train: robot {args.robot!r} names no default dataset; pass --dataset\n")
    out = args.out or Path("runs") / f"{args.robot}_train"
    cfg = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                      validate_every=args.validate_every, checkpoint_every=args.checkpoint_every,
                      seed=args.seed, mirror_p=features.mirror_p, execute_steps=features.execute_steps,
                      val_max_steps=features.val_max_steps, model=features.model_config().to_dict())
    try:
        episodes = load_minari_episodes(dataset_id, robot=args.robot)
    except (FileNotFoundError, KeyError, ValueError) as e:
        p.exit(1, f"ditree-train: {e}\n")
    mcfg = ModelConfig.from_dict(cfg.model)
    train_eps, val_eps = split_episodes(episodes, cfg.val_fraction, cfg.seed)
    train_ds = ChunkDataset(train_eps, mcfg.horizon, features)
    val_ds = ChunkDataset(val_eps, mcfg.horizon, features)
    print(f"{dataset_id}: {len(episodes)} episodes, {len(train_ds)} training samples, "
          f"{len(val_ds)} held out; model {parameter_count(FlowNet(mcfg)):,} parameters", file=sys.stderr)
    ckpt = fit(train_ds, val_ds, cfg, out, robot=args.robot, dataset_id=dataset_id,
               problems=validation_problems(robot=args.robot), progress=not args.no_progress)
    print(f"final checkpoint: {out / 'final.pt'}  loss curve: {out / 'loss.png'}", file=sys.stderr)
    if args.ship:
        dst.parent.mkdir(parents=True, exist_ok=True)
        src = out / "best.pt" if (out / "best.pt").exists() else out / "final.pt"
        ship_checkpoint(src, dst)
        print(f"shipping {src}", file=sys.stderr)
        print(f"shipped: {dst} ({dst.stat().st_size / 1e6:.1f} MB)", file=sys.stderr)
    print(json.dumps({"final_train_loss": ckpt.training["final_train_loss"],
                      "final_val_loss": ckpt.training["final_val_loss"],
                      "validation": ckpt.training["validation"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
