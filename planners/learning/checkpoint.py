"""Policy checkpoints: one self-describing file per trained policy.

A checkpoint is a ``torch.save`` dict of plain types and tensors only, so it loads with
``torch.load(weights_only=True)`` (no pickled code runs) on any device::

    format          "ditree-flow-policy"
    format_version  FORMAT_VERSION
    robot           "car"
    model_config    ModelConfig.to_dict()
    normalization   Normalization.to_dict() (dataset statistics and action bounds)
    dataset_id      the Minari dataset it was trained on
    training        figures: steps, wall time, final losses, validation history, ...
    state_dict      the (EMA) network weights

Loading checks each of these and raises :class:`CheckpointError` with what is wrong and what to
do: a missing file, a file that is not a checkpoint (corrupt or truncated), another format
version, another robot, or weights that do not fit the stored config.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from .model import FlowNet, ModelConfig

FORMAT = "ditree-flow-policy"
FORMAT_VERSION = 1

#: What each robot's policy must look like: action size and local-map side.
ROBOT_SHAPES = {"car": {"action_dim": 2, "map_size": 20}, "ant": {"action_dim": 8, "map_size": 16}}

_REQUIRED = ("format", "format_version", "robot", "model_config", "normalization", "dataset_id",
             "training", "state_dict")


class CheckpointError(RuntimeError):
    """A policy checkpoint is missing, unreadable or does not fit what it is loaded for."""


@dataclass
class Checkpoint:
    """The contents of a policy checkpoint (see the module docstring)."""

    robot: str
    model_config: ModelConfig
    normalization: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    dataset_id: str = ""
    training: dict[str, Any] = field(default_factory=dict)
    path: str = ""

    def to_payload(self) -> dict[str, Any]:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "robot": self.robot,
                "model_config": self.model_config.to_dict(), "normalization": self.normalization,
                "dataset_id": self.dataset_id, "training": self.training,
                "state_dict": {k: v.detach().cpu() for k, v in self.state_dict.items()}}


def atomic_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` to a temporary file beside ``path``, then rename: never a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    try:
        torch.save(obj, tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make a shipped file unreadable to others
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def save_checkpoint(ckpt: Checkpoint, path: str | Path) -> Path:
    """Write ``ckpt`` to ``path`` atomically; returns the path."""
    atomic_save(ckpt.to_payload(), path)
    return Path(path)


def read_payload(path: str | Path) -> dict[str, Any]:
    """``torch.load`` a file written by this module, turning every failure into a CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"policy checkpoint not found: {path}. Train one with "
                              "`ditree-train car --out DIR` or reinstall ditree to get the shipped one.")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        first = (str(e).strip().splitlines() or [""])[0][:300]
        raise CheckpointError(f"{path} is not a readable ditree checkpoint (corrupt or truncated?): "
                              f"{type(e).__name__}: {first}") from e
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path} holds a {type(payload).__name__}, not a ditree checkpoint dict")
    return payload


def load_checkpoint(path: str | Path, robot: str | None = None) -> Checkpoint:
    """Read and check a policy checkpoint; ``robot`` (e.g. "car") must match the stored one."""
    payload = read_payload(path)
    if payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint (format={payload.get('format')!r})")
    version = payload.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format version {version}, this ditree reads "
                              f"version {FORMAT_VERSION}; retrain with `ditree-train` or use a matching "
                              "ditree release")
    missing = [k for k in _REQUIRED if k not in payload]
    if missing:
        raise CheckpointError(f"{path} lacks the entries {missing}")
    if robot is not None and payload["robot"] != robot:
        raise CheckpointError(f"{path} was trained for robot {payload['robot']!r}, not {robot!r}")
    try:
        cfg = ModelConfig.from_dict(payload["model_config"])
    except (TypeError, KeyError) as e:
        raise CheckpointError(f"{path} has an unreadable model_config: {e}") from e
    shape = ROBOT_SHAPES.get(payload["robot"])
    if shape is not None:
        for key, want in shape.items():
            if getattr(cfg, key) != want:
                raise CheckpointError(f"{path}: {key} is {getattr(cfg, key)} but robot "
                                      f"{payload['robot']!r} needs {want}")
    _check_features(path, payload["robot"], cfg, payload["normalization"])
    return Checkpoint(robot=payload["robot"], model_config=cfg, normalization=payload["normalization"],
                      state_dict=payload["state_dict"], dataset_id=payload["dataset_id"],
                      training=payload["training"], path=str(path))


def _check_features(path, robot: str, cfg: ModelConfig, normalization: Any) -> None:
    """The network's feature width must be what this ditree builds for the robot."""
    from .features import FEATURES
    from .policy import GOAL_SCALES

    features = FEATURES.get(robot)
    if features is None or not isinstance(normalization, dict):
        return
    scales = normalization.get("goal_scales", GOAL_SCALES)
    want = features.cond_width(cfg.action_dim, len(scales))
    if cfg.cond_dim != want:
        raise CheckpointError(f"{path}: the network takes {cfg.cond_dim} robot features but this ditree "
                              f"builds {want} for the {robot} (another feature version?); retrain with "
                              f"`ditree-train {robot}`")


def build_model(ckpt: Checkpoint) -> FlowNet:
    """The network of a checkpoint with its weights loaded (strictly: every tensor must fit)."""
    model = FlowNet(ckpt.model_config)
    try:
        model.load_state_dict(ckpt.state_dict, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{ckpt.path or 'checkpoint'}: the weights do not fit the stored "
                              f"model config: {' '.join(str(e).split())[:400]}") from e
    return model.eval()
