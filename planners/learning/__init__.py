"""The learning half of DiTree: a flow-matching policy over action chunks and its sampler.

``FlowPolicy`` maps (local map, robot obs, previous action, relative goal) to action chunks;
``FlowSampler`` plugs it into the tree search; ``ditree-train`` (:mod:`.train`) fits it to an
expert Minari dataset. Needs the ``learn`` extra (torch, minari, h5py).
"""

from .checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from .model import FlowNet, ModelConfig
from .policy import FlowPolicy, Normalization, condition_features
from .sampler import FlowSampler, default_checkpoint

__all__ = ["Checkpoint", "CheckpointError", "FlowNet", "FlowPolicy", "FlowSampler", "ModelConfig",
           "Normalization", "condition_features", "default_checkpoint", "load_checkpoint",
           "save_checkpoint"]
