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
do: a missing file, a file that is not a checkpoint (corrupt or truncated, or a pickle that is not
plain weights), another format version, another robot, unreadable normalisation statistics,
non-finite weights, or weights that do not fit the stored config. :func:`check_metadata` runs the
checks that need no weights; the exported inference graph (:mod:`planners.learning.graph`) carries
the same metadata and is checked by it too, without torch.

torch is imported by the functions that read or write weights only, so that planning from an
exported graph never imports it.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .config import ModelConfig

if TYPE_CHECKING:
    import torch

    from .model import FlowNet

FORMAT = "ditree-flow-policy"
FORMAT_VERSION = 1

#: The network shapes a robot's policy must have, from its registered features' model defaults.
SHAPE_KEYS = ("action_dim", "map_size")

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
    state_dict: dict[str, torch.Tensor] | None
    dataset_id: str = ""
    training: dict[str, Any] = field(default_factory=dict)
    path: str = ""

    def to_payload(self) -> dict[str, Any]:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "robot": self.robot,
                "model_config": self.model_config.to_dict(), "normalization": self.normalization,
                "dataset_id": self.dataset_id, "training": self.training,
                "state_dict": {k: v.detach().cpu() for k, v in self.state_dict.items()}}


def atomic_write(path: str | Path, write: Callable[[str], None]) -> Path:
    """``write(tmp)`` into a temporary file beside ``path``, then rename it there: never a
    half-written file. The file gets the usual permissions (mkstemp's 0600 would make a shipped
    file unreadable to others)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def atomic_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` ``obj`` to ``path`` through :func:`atomic_write`."""
    import torch

    atomic_write(path, lambda tmp: torch.save(obj, tmp))


def save_checkpoint(ckpt: Checkpoint, path: str | Path, graph: bool = False) -> Path:
    """Write ``ckpt`` to ``path`` atomically; returns the path.

    With ``graph`` the exported inference graph is written beside it too (``NAME.onnx``,
    :func:`planners.learning.graph.export_graph`), so that planning loads without torch. Any older
    graph beside ``path`` is stale once the weights change and is never used.
    """
    atomic_save(ckpt.to_payload(), path)
    if graph:
        from .graph import export_graph

        export_graph(ckpt, path)
    return Path(path)


def require_file(path: str | Path) -> Path:
    """``path`` as a Path; a CheckpointError saying what to do if there is no such file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"policy checkpoint not found: {path}. Train one with "
                              "`ditree-train car --out DIR` or reinstall ditree to get the shipped one.")
    return path


def read_payload(path: str | Path) -> dict[str, Any]:
    """``torch.load`` a file written by this module, turning every failure into a CheckpointError.

    Only plain weights load (``weights_only=True``): a pickle that would run code is refused.
    """
    import pickle

    import torch

    path = require_file(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        lines = [ln.strip() for ln in str(e).splitlines() if "GLOBAL" in ln.upper()]
        if lines:  # a pickle that names code to run (weights_only refused it)
            raise CheckpointError(f"{path} refused: not a plain weights file ({lines[0][:200]})") from e
        raise CheckpointError(f"{path} is not a readable ditree checkpoint (corrupt or truncated?): "
                              "the pickle stream is damaged") from e
    except Exception as e:
        first = (str(e).strip().splitlines() or [""])[0][:300]
        raise CheckpointError(f"{path} is not a readable ditree checkpoint (corrupt or truncated?): "
                              f"{type(e).__name__}: {first}") from e
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path} holds a {type(payload).__name__}, not a ditree checkpoint dict")
    return payload


def check_metadata(path: Any, meta: dict[str, Any], robot: str | None = None) -> ModelConfig:
    """Check everything of a checkpoint but its weights (format, version, robot, network shapes,
    feature width, normalisation); returns the model config. Raises :class:`CheckpointError`."""
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint (format={meta.get('format')!r})")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format version {version}, this ditree reads "
                              f"version {FORMAT_VERSION}; retrain with `ditree-train` or use a matching "
                              "ditree release")
    missing = [k for k in _REQUIRED if k not in meta and k != "state_dict"]
    if missing:
        raise CheckpointError(f"{path} lacks the entries {missing}")
    if robot is not None and meta["robot"] != robot:
        raise CheckpointError(f"{path} was trained for robot {meta['robot']!r}, not {robot!r}; use a "
                              f"checkpoint trained for the {robot} (or plan with --robot {meta['robot']})")
    try:
        cfg = ModelConfig.from_dict(meta["model_config"])
    except (TypeError, KeyError, ValueError) as e:
        raise CheckpointError(f"{path} has an unreadable model_config: {e}") from e
    shape = _robot_shape(meta["robot"])
    if shape is not None:
        for key, want in shape.items():
            if getattr(cfg, key) != want:
                raise CheckpointError(f"{path}: {key} is {getattr(cfg, key)} but robot "
                                      f"{meta['robot']!r} needs {want}")
    from .normalization import Normalization
    try:
        Normalization.from_dict(meta["normalization"])
    except ValueError as e:
        raise CheckpointError(f"{path}: {e}") from e
    _check_features(path, meta["robot"], cfg, meta["normalization"])
    return cfg


def load_checkpoint(path: str | Path, robot: str | None = None) -> Checkpoint:
    """Read and check a policy checkpoint; ``robot`` (e.g. "car") must match the stored one."""
    payload = read_payload(path)
    if "state_dict" not in payload and payload.get("format") == FORMAT:
        raise CheckpointError(f"{path} lacks the entries ['state_dict']")
    cfg = check_metadata(path, payload, robot)
    _check_weights(path, payload["state_dict"])
    return Checkpoint(robot=payload["robot"], model_config=cfg, normalization=payload["normalization"],
                      state_dict=payload["state_dict"], dataset_id=payload["dataset_id"],
                      training=payload["training"], path=str(path))


def _check_weights(path: Any, state_dict: Any) -> None:
    """Every entry a tensor, every floating-point tensor finite."""
    import torch

    if not isinstance(state_dict, dict) or not state_dict:
        raise CheckpointError(f"{path}: state_dict is not a non-empty dict of tensors")
    for name, t in state_dict.items():
        if not isinstance(t, torch.Tensor):
            raise CheckpointError(f"{path}: weight {name!r} is a {type(t).__name__}, not a tensor")
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise CheckpointError(f"{path}: weight {name!r} holds NaN or infinite values; the file is "
                                  "damaged or the training diverged")


def _registered_features(robot: str):
    """The robot's policy features, or None for a robot that is not registered or has none."""
    from .features import robot_features

    try:
        return robot_features(robot)
    except ValueError:
        return None


def _robot_shape(robot: str) -> dict[str, Any] | None:
    """The :data:`SHAPE_KEYS` a registered robot's policy must have (None: not registered)."""
    features = _registered_features(robot)
    if features is None:
        return None
    return {k: features.model[k] for k in SHAPE_KEYS if k in features.model}


def _check_features(path, robot: str, cfg: ModelConfig, normalization: Any) -> None:
    """The network's feature width must be what this ditree builds for the robot."""
    from .normalization import GOAL_SCALES

    features = _registered_features(robot)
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
    from .model import build_network

    if ckpt.state_dict is None:
        raise CheckpointError(f"{ckpt.path or 'checkpoint'} was read without its weights")
    model = build_network(ckpt.model_config)
    try:
        model.load_state_dict(ckpt.state_dict, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{ckpt.path or 'checkpoint'}: the weights do not fit the stored "
                              f"model config: {' '.join(str(e).split())[:400]}") from e
    return model.eval()
