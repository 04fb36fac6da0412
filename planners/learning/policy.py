"""The flow-matching policy: normalisation, the conditioning features, and sampling.

One function, :func:`condition_features`, turns raw observations into network inputs. Training
(:mod:`planners.learning.train`) and planning (:class:`FlowPolicy`, hence the sampler) both call
it with the :class:`Normalization` stored in the checkpoint, so the two cannot drift apart (the
paper's code normalises v, D and delta at planning time only: FACTS §13.1 and §13.5).

Raw observation (all in physical units, batched):
    * ``local_map[B, N, N]``: 0 free / 1 wall, robot frame (rows = left axis, columns = forward);
    * ``robot_obs[B, k]``: the robot's features (:mod:`planners.learning.features`; the car's
      ``(v, D, delta)``, the ant's 29 posture and velocity values);
    * ``prev_action[B, m]``: the last executed action (zeros at the root);
    * ``rel_goal[B, 2]``: the target relative to the robot [m] (the car: in its frame
      ``(forward, left)``; the ant: world-aligned, like its map).

Network inputs:
    * the map rescaled to -1 (free) / +1 (wall);
    * ``(robot_obs - mean) / std`` and ``(prev_action - mean) / std`` with the dataset statistics
      (the previous action is normalised like any other action, zeros included);
    * goal features ``(u_1, u_2, tanh(r / s_1), tanh(r / s_2))``: the exact direction
      ``u = g / sqrt(r^2 + 0.01)`` at every range, and the distance ``r`` squashed at the scale
      of the local window and at maze scale (car 4 m and 16 m, ant 8 m and 32 m; stored in the
      normalisation), so a goal 10 m away still differs from one 20 m away (a per-component
      ``tanh`` would saturate both and blur the direction).

Actions are modelled in normalised space ``(a - mean) / std`` and mapped back with
``a * std + mean`` then clipped to the robot's action bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .checkpoint import Checkpoint, CheckpointError, build_model, load_checkpoint
from .model import FlowNet

GOAL_SCALES = (4.0, 16.0)  # the car's; checkpoints made before the ant store none
BACKENDS = ("torch", "torchscript", "onnxruntime")
DEFAULT_BACKEND = "auto"  # ONNX Runtime where installed (fastest measured), else TorchScript
_STD_FLOOR = 1e-3


@dataclass
class Normalization:
    """Per-dimension statistics of the training data, stored in the checkpoint.

    Attributes:
        action_mean, action_std: ``[m]`` over all actions of the dataset.
        robot_obs_mean, robot_obs_std: ``[k]`` over the robot features of every sample.
        action_low, action_high: ``[m]`` the robot's action bounds (outputs are clipped to them).
        lateral_action: index of the action that mirrors (``u_delta``), or -1.
        lateral_obs: index of the robot observation that mirrors (``delta``), or -1.
        goal_scales: the distance scales [m] of the goal features.
    """

    action_mean: np.ndarray
    action_std: np.ndarray
    robot_obs_mean: np.ndarray
    robot_obs_std: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    lateral_action: int = 1
    lateral_obs: int = 2
    goal_scales: tuple[float, ...] = GOAL_SCALES

    def __post_init__(self) -> None:
        for name in ("action_mean", "action_std", "robot_obs_mean", "robot_obs_std", "action_low",
                     "action_high"):
            arr = np.asarray(getattr(self, name), dtype=np.float32).reshape(-1)
            if not np.isfinite(arr).all():
                raise ValueError(f"normalisation {name} is not finite: {arr}")
            setattr(self, name, arr)
        if (self.action_std <= 0).any() or (self.robot_obs_std <= 0).any():
            raise ValueError("normalisation standard deviations must be positive")
        self.goal_scales = tuple(float(x) for x in self.goal_scales)
        if not self.goal_scales or min(self.goal_scales) <= 0:
            raise ValueError(f"goal_scales must be positive, got {self.goal_scales}")

    @classmethod
    def from_data(cls, actions: np.ndarray, robot_obs: np.ndarray, action_low, action_high,
                  lateral_action: int = 1, lateral_obs: int = 2, mirrored: bool = True,
                  goal_scales: tuple[float, ...] = GOAL_SCALES) -> Normalization:
        """Statistics of ``actions[N, m]`` and ``robot_obs[N, k]``.

        With ``mirrored`` (the mirror augmentation is on) the mean of the lateral dimensions is
        set to 0: the augmented data are symmetric, whatever the raw data's bias.
        """
        a_mean, a_std = actions.mean(0), np.maximum(actions.std(0), _STD_FLOOR)
        o_mean, o_std = robot_obs.mean(0), np.maximum(robot_obs.std(0), _STD_FLOOR)
        if mirrored:
            if lateral_action >= 0:
                a_mean[lateral_action] = 0.0
                a_std[lateral_action] = max(np.sqrt(np.mean(actions[:, lateral_action] ** 2)), _STD_FLOOR)
            if lateral_obs >= 0:
                o_mean[lateral_obs] = 0.0
                o_std[lateral_obs] = max(np.sqrt(np.mean(robot_obs[:, lateral_obs] ** 2)), _STD_FLOOR)
        return cls(a_mean, a_std, o_mean, o_std, action_low, action_high, lateral_action, lateral_obs,
                   goal_scales)

    def to_dict(self) -> dict[str, Any]:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else list(v) if isinstance(v, tuple) else v)
                for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalization:
        return cls(**d)

    def normalize_actions(self, a: np.ndarray) -> np.ndarray:
        return ((a - self.action_mean) / self.action_std).astype(np.float32)

    def unnormalize_actions(self, a: np.ndarray) -> np.ndarray:
        return np.asarray(a, dtype=np.float64) * self.action_std + self.action_mean


def condition_features(norm: Normalization, local_map: np.ndarray, robot_obs: np.ndarray,
                       prev_action: np.ndarray, rel_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raw observations -> ``(map[B, N, N] in -1/+1, cond[B, COND_DIM])``, float32.

    The single place where observations become network inputs, for training and planning alike
    (see the module docstring for the choices).
    """
    m = np.asarray(local_map, dtype=np.float32) * 2.0 - 1.0
    o = (np.asarray(robot_obs, dtype=np.float32) - norm.robot_obs_mean) / norm.robot_obs_std
    p = (np.asarray(prev_action, dtype=np.float32) - norm.action_mean) / norm.action_std
    g = np.asarray(rel_goal, dtype=np.float32)
    r = np.sqrt((g * g).sum(-1, keepdims=True))
    u = g / np.sqrt(r * r + 0.01)
    goal = [u] + [np.tanh(r / s) for s in norm.goal_scales]
    cond = np.concatenate([o, p] + goal, axis=-1).astype(np.float32)
    return m, cond


def mirror(local_map: np.ndarray, robot_obs: np.ndarray, prev_action: np.ndarray, rel_goal: np.ndarray,
           actions: np.ndarray, norm: Normalization) -> tuple[np.ndarray, ...]:
    """Reflect raw samples about the robot's forward axis (FACTS §7 "mirror").

    Flips the map's lateral (row) axis and negates the goal's lateral component, ``delta`` and
    every ``u_delta`` (the previous action's and the chunk's). Returns new arrays.

    Raises:
        ValueError: the robot has no mirror symmetry (``lateral_action`` and ``lateral_obs`` -1).
    """
    if norm.lateral_action < 0 and norm.lateral_obs < 0:
        raise ValueError("this robot's features have no mirror symmetry; train with mirror_p = 0")
    local_map = local_map[..., ::-1, :].copy()
    robot_obs = robot_obs.copy()
    prev_action = prev_action.copy()
    rel_goal = rel_goal.copy()
    actions = actions.copy()
    rel_goal[..., 1] *= -1
    if norm.lateral_obs >= 0:
        robot_obs[..., norm.lateral_obs] *= -1
    if norm.lateral_action >= 0:
        prev_action[..., norm.lateral_action] *= -1
        actions[..., norm.lateral_action] *= -1
    return local_map, robot_obs, prev_action, rel_goal, actions


class _Backend:
    """A velocity function ``(x, t, map, cond) -> v`` over numpy float32 arrays."""

    def __init__(self, model: FlowNet, kind: str, num_threads: int):
        if kind not in BACKENDS:
            raise ValueError(f"unknown backend {kind!r}; choose from {', '.join(BACKENDS)}")
        self.kind = kind
        model = model.eval()
        cfg = model.cfg
        example = (torch.zeros(1, cfg.horizon, cfg.action_dim), torch.zeros(1),
                   torch.zeros(1, cfg.map_size, cfg.map_size), torch.zeros(1, cfg.cond_dim))
        if kind == "torch":
            self._fn = model
        elif kind == "torchscript":
            with torch.inference_mode(False), torch.no_grad():
                self._fn = torch.jit.freeze(torch.jit.trace(model, example, check_trace=False))
        else:
            self._session = _onnx_session(model, example, num_threads)

    def __call__(self, x: np.ndarray, t: np.ndarray, m: np.ndarray, c: np.ndarray) -> np.ndarray:
        if self.kind == "onnxruntime":
            return self._session.run(None, {"x": x, "t": t, "map": m, "cond": c})[0]
        with torch.no_grad():
            out = self._fn(torch.from_numpy(x), torch.from_numpy(t), torch.from_numpy(m),
                           torch.from_numpy(c))
        return out.numpy()


def resolve_backend(backend: str) -> str:
    """``"auto"`` -> "onnxruntime" when ``onnxruntime`` and ``onnx`` (the exporter) import, else
    "torchscript"; any other name is returned unchanged."""
    if backend != "auto":
        return backend
    import importlib.util

    have = all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxruntime"))
    return "onnxruntime" if have else "torchscript"


def _onnx_session(model: FlowNet, example: tuple, num_threads: int):
    """Export the network to ONNX in memory and open an ONNX Runtime session on it."""
    import io
    import warnings

    try:
        import onnxruntime as ort
    except ImportError as e:
        raise ImportError("the onnxruntime backend needs `pip install onnxruntime onnx`") from e
    buf = io.BytesIO()
    names = ["x", "t", "map", "cond"]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(model, example, buf, dynamo=False, input_names=names, output_names=["v"],
                              dynamic_axes={k: {0: "batch"} for k in names + ["v"]}, opset_version=17)
    except Exception as e:  # the exporter raises its own error types when `onnx` is missing
        raise ImportError(f"ONNX export failed ({e}); the onnxruntime backend needs "
                          "`pip install onnx`") from e
    so = ort.SessionOptions()
    so.intra_op_num_threads = num_threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(buf.getvalue(), so, providers=["CPUExecutionProvider"])


class FlowPolicy:
    """A trained velocity network plus its normalisation: observations -> action chunks.

    Args:
        model: the velocity network (its weights are used as they are; pass EMA weights).
        norm: the dataset statistics the network was trained with.
        robot: the robot name the checkpoint was trained for.
        euler_steps: K, Euler steps from noise (t = 0) to data (t = 1); 1 is the paper's choice.
        backend: "torch", "torchscript", "onnxruntime" or "auto" (see :func:`resolve_backend` and
            ``benchmarks/policy_latency.py``).
        num_threads: torch / ONNX Runtime intra-op threads; None leaves torch's setting alone.
    """

    def __init__(self, model: FlowNet, norm: Normalization, robot: str = "car", euler_steps: int = 1,
                 backend: str = DEFAULT_BACKEND, num_threads: int | None = 1):
        if euler_steps < 1:
            raise ValueError(f"euler_steps must be >= 1, got {euler_steps}")
        if num_threads is not None:
            torch.set_num_threads(num_threads)
        self.model = model.eval()
        self.cfg = model.cfg
        self.norm = norm
        self.robot = robot
        self.euler_steps = int(euler_steps)
        self.backend = resolve_backend(backend)
        self._velocity = _Backend(self.model, self.backend, num_threads or 1)
        self.checkpoint: Checkpoint | None = None

    @classmethod
    def from_checkpoint(cls, source: str | Path | Checkpoint, robot: str | None = None,
                        **kw: Any) -> FlowPolicy:
        """Load a checkpoint file (or use a loaded one); ``robot`` checks it was trained for that robot."""
        ckpt = source if isinstance(source, Checkpoint) else load_checkpoint(source, robot=robot)
        if robot is not None and ckpt.robot != robot:
            raise CheckpointError(f"the checkpoint was trained for robot {ckpt.robot!r}, not {robot!r}")
        policy = cls(build_model(ckpt), Normalization.from_dict(ckpt.normalization), ckpt.robot, **kw)
        policy.checkpoint = ckpt
        return policy

    @property
    def horizon(self) -> int:
        return self.cfg.horizon

    def predict_action(self, obs: dict[str, np.ndarray], noise: np.ndarray | None = None,
                       rng: np.random.Generator | None = None) -> np.ndarray:
        """Sample one action chunk per observation: ``obs`` -> ``actions[B, T, m]`` (physical, clipped).

        Args:
            obs: ``local_map[B,N,N]``, ``robot_obs[B,k]``, ``prev_action[B,m]``, ``rel_goal[B,2]``.
            noise: the starting noise ``[B, T, m]``; drawn from ``rng`` (or a fresh seeded-by-OS
                generator) when None.
            rng: numpy generator for the noise.
        """
        m, c = condition_features(self.norm, obs["local_map"], obs["robot_obs"], obs["prev_action"],
                                  obs["rel_goal"])
        B = m.shape[0]
        shape = (B, self.cfg.horizon, self.cfg.action_dim)
        if noise is None:
            noise = (rng if rng is not None else np.random.default_rng()).standard_normal(shape)
        x = np.asarray(noise, dtype=np.float32).reshape(shape)
        dt = 1.0 / self.euler_steps
        for k in range(self.euler_steps):
            t = np.full(B, k * dt, dtype=np.float32)
            x = x + dt * self._velocity(x, t, m, c)
        return np.clip(self.norm.unnormalize_actions(x), self.norm.action_low, self.norm.action_high)
