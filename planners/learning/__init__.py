"""The learning half of DiTree: a flow-matching policy over action chunks and its sampler.

``FlowPolicy`` maps (local map, robot obs, previous action, relative goal) to action chunks;
``FlowSampler`` plugs it into the tree search; ``ditree-train`` (:mod:`.train`) fits it to an
expert Minari dataset. Training needs the ``learn`` extra (torch, minari, h5py, onnx); planning
from a checkpoint with its exported graph needs only onnxruntime (:mod:`.graph`).

The names below are imported on first use, so that ``import planners.learning`` does not import
torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "Checkpoint": "checkpoint", "CheckpointError": "checkpoint", "load_checkpoint": "checkpoint",
    "save_checkpoint": "checkpoint", "ModelConfig": "config", "FlowNet": "model",
    "FlowPolicy": "policy", "Normalization": "normalization", "condition_features": "normalization",
    "FlowSampler": "sampler", "default_checkpoint": "sampler",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
