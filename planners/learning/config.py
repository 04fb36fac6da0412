"""The network's shapes and widths, readable without torch (planning loads them from the graph).

:class:`ModelConfig` is stored in every checkpoint and in every exported inference graph, so a
planner that runs the graph with ONNX Runtime knows the chunk and map shapes without importing
torch (:mod:`planners.learning.graph`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

#: The network kinds a checkpoint may hold (:attr:`ModelConfig.architecture`).
ARCHITECTURES = ("unet", "one-step")


@dataclass
class ModelConfig:
    """Shapes and widths of :class:`FlowNet` (stored in every checkpoint).

    Attributes:
        horizon: actions per chunk ``T`` (divisible by ``2 ** (len(widths) - 1)``).
        action_dim: ``m``.
        map_size: the local map is ``map_size x map_size``.
        cond_dim: length of the robot feature vector (robot obs, previous action, goal features).
        widths: channels per UNet level; each level after the first halves the sequence.
        map_channels: channels of the three map-encoder convolutions.
        embed_dim: width of the map embedding, the time embedding and the fused condition.
        time_scale: the network sees ``time_scale * t`` for ``t`` in ``[0, 1]``.
        groups: GroupNorm groups.
        architecture: ``"unet"``, the flow-matching velocity network (:class:`FlowNet`), or
            ``"one-step"``, a compact network distilled from one (:class:`OneStepNet`,
            :mod:`planners.learning.distill`) that maps the noise straight to the chunk: it is
            exported with the same inputs and returns the velocity of the one Euler step that
            lands on its prediction, so it runs with ``euler_steps=1`` only.
        student_hidden / student_layers: width and depth of the one-step network's MLP.
    """

    horizon: int = 64
    action_dim: int = 2
    map_size: int = 20
    cond_dim: int = 9
    widths: tuple[int, ...] = (32, 64, 128)
    map_channels: tuple[int, int, int] = (16, 32, 32)
    embed_dim: int = 128
    time_scale: float = 100.0
    groups: int = 8
    architecture: str = "unet"
    student_hidden: int = 256
    student_layers: int = 2

    def __post_init__(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"unknown architecture {self.architecture!r}; choose from "
                             f"{', '.join(ARCHITECTURES)}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["widths"] = list(self.widths)
        d["map_channels"] = list(self.map_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        d = dict(d)
        d["widths"] = tuple(d["widths"])
        d["map_channels"] = tuple(d["map_channels"])
        return cls(**d)
