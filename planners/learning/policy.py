"""The flow-matching policy: observations -> action chunks, from a checkpoint or a network.

The inputs (normalisation and conditioning features) are built by
:mod:`planners.learning.normalization`, shared with training. The velocity network runs on one of
these backends:

* ``"graph"``: the checkpoint's exported ONNX graph, opened with ONNX Runtime, with no torch
  import at all (:mod:`planners.learning.graph`; a load of a few hundredths of a second);
* ``"onnxruntime"``: the network exported to ONNX in memory at load time (needs torch and onnx);
* ``"torchscript"`` / ``"torch"``: the network in torch.

``"auto"`` (the default) takes the graph when it is there and current, else falls back to torch
(ONNX Runtime over an in-memory export where ``onnx`` is installed, else TorchScript) and says so
once per checkpoint: that load takes seconds, mostly importing torch.

Actions are modelled in normalised space ``(a - mean) / std`` and mapped back with
``a * std + mean`` then clipped to the robot's action bounds.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .checkpoint import Checkpoint, CheckpointError
from .config import ModelConfig
from .graph import run_session
from .normalization import GOAL_SCALES, Normalization, condition_features, mirror

if TYPE_CHECKING:
    from .model import FlowNet

__all__ = ["BACKENDS", "DEFAULT_BACKEND", "GOAL_SCALES", "FlowPolicy", "Normalization",
           "condition_features", "mirror", "resolve_backend"]

BACKENDS = ("graph", "torch", "torchscript", "onnxruntime")
DEFAULT_BACKEND = "auto"  # the exported graph where it is current, else see resolve_backend
_WARNED: set[str] = set()


class _Backend:
    """A velocity function ``(x, t, map, cond) -> v`` over numpy float32 arrays."""

    def __init__(self, model: FlowNet, kind: str, num_threads: int):
        import torch

        if kind not in BACKENDS or kind == "graph":
            raise ValueError(f"unknown torch backend {kind!r}; choose from torch, torchscript, onnxruntime")
        self.kind = kind
        model = model.eval()
        if kind == "torch":
            self._fn = model
        elif kind == "torchscript":
            from .graph import example_inputs

            with torch.inference_mode(False), torch.no_grad():
                self._fn = torch.jit.freeze(torch.jit.trace(model, example_inputs(model.cfg),
                                                            check_trace=False))
        else:
            self._session = _onnx_session(model, num_threads)

    def __call__(self, x: np.ndarray, t: np.ndarray, m: np.ndarray, c: np.ndarray) -> np.ndarray:
        if self.kind == "onnxruntime":
            return run_session(self._session, x, t, m, c)
        import torch

        with torch.no_grad():
            out = self._fn(torch.from_numpy(x), torch.from_numpy(t), torch.from_numpy(m),
                           torch.from_numpy(c))
        return out.numpy()


def resolve_backend(backend: str) -> str:
    """The torch backend ``"auto"`` falls back to without a graph: "onnxruntime" when
    ``onnxruntime`` and ``onnx`` (the exporter) import, else "torchscript"; any other name is
    returned unchanged."""
    if backend != "auto":
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; choose from auto, {', '.join(BACKENDS)}")
        return backend
    import importlib.util

    have = all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxruntime"))
    return "onnxruntime" if have else "torchscript"


def _onnx_session(model: FlowNet, num_threads: int):
    """Export the network to ONNX in memory and open an ONNX Runtime session on it."""
    from .graph import export_onnx, ort_session

    try:
        import onnxruntime  # noqa: F401
    except ImportError as e:
        raise ImportError("the onnxruntime backend needs `pip install onnxruntime onnx`") from e
    return ort_session(export_onnx(model), num_threads)


class FlowPolicy:
    """A trained velocity network plus its normalisation: observations -> action chunks.

    Build one from a network with ``FlowPolicy(model, norm, ...)`` or from a checkpoint with
    :meth:`from_checkpoint` (which prefers the exported graph: no torch).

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
        import torch

        if num_threads is not None:
            torch.set_num_threads(num_threads)
        kind = resolve_backend(backend)
        if kind == "graph":
            raise ValueError("the graph backend runs an exported checkpoint: use "
                             "FlowPolicy.from_checkpoint(path, backend='graph')")
        self._setup(model.cfg, norm, robot, euler_steps, kind, _Backend(model.eval(), kind, num_threads or 1))
        self.model: FlowNet | None = model

    def _setup(self, cfg: ModelConfig, norm: Normalization, robot: str, euler_steps: int, backend: str,
               velocity) -> None:
        if euler_steps < 1:
            raise ValueError(f"euler_steps must be >= 1, got {euler_steps}")
        if cfg.architecture == "one-step" and euler_steps != 1:
            raise ValueError(f"a one-step (distilled) policy maps noise to actions in one step; "
                             f"euler_steps must be 1, got {euler_steps}")
        self.cfg = cfg
        self.norm = norm
        self.robot = robot
        self.euler_steps = int(euler_steps)
        self.backend = backend
        self._velocity = velocity
        self.checkpoint: Checkpoint | None = None
        self.model = None

    @classmethod
    def from_checkpoint(cls, source: str | Path | Checkpoint, robot: str | None = None,
                        euler_steps: int = 1, backend: str = DEFAULT_BACKEND,
                        num_threads: int | None = 1) -> FlowPolicy:
        """Load a checkpoint file (or use a loaded one); ``robot`` checks it was trained for that robot.

        With ``backend`` "auto" or "graph" and a file path, the exported graph beside the file
        (``NAME.onnx``) is used when it is current; "auto" falls back to the weights (importing
        torch) and warns once per file, "graph" raises :class:`CheckpointError` instead.
        """
        if euler_steps < 1:
            raise ValueError(f"euler_steps must be >= 1, got {euler_steps}")
        if backend not in ("auto", *BACKENDS):
            raise ValueError(f"unknown backend {backend!r}; choose from auto, {', '.join(BACKENDS)}")
        if backend in ("auto", "graph") and not isinstance(source, Checkpoint):
            from .graph import open_graph

            graph, why = open_graph(source, robot=robot, num_threads=num_threads or 1)
            if graph is not None:
                policy = cls.__new__(cls)
                policy._setup(graph.checkpoint.model_config, Normalization.from_dict(
                    graph.checkpoint.normalization), graph.checkpoint.robot, euler_steps, "graph", graph)
                policy.checkpoint = graph.checkpoint
                return policy
            if backend == "graph":
                raise CheckpointError(f"{source}: cannot use its inference graph: {why}")
            key = str(Path(source).resolve())
            if key not in _WARNED:
                _WARNED.add(key)
                warnings.warn(f"policy {source}: {why}; loading the weights with torch instead (a few "
                              f"seconds; write the graph with `ditree-train {robot or 'car'} --export "
                              f"{source}`)", RuntimeWarning, stacklevel=2)
        elif backend == "graph":
            raise CheckpointError("the graph backend needs a checkpoint file path, not a loaded Checkpoint")
        from .checkpoint import build_model, load_checkpoint

        ckpt = source if isinstance(source, Checkpoint) else load_checkpoint(source, robot=robot)
        if robot is not None and ckpt.robot != robot:
            raise CheckpointError(f"the checkpoint was trained for robot {ckpt.robot!r}, not {robot!r}")
        policy = cls(build_model(ckpt), Normalization.from_dict(ckpt.normalization), ckpt.robot,
                     euler_steps=euler_steps, backend=backend, num_threads=num_threads)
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
