"""The velocity network of the flow-matching policy: a map encoder and a 1-D conditional UNet.

The network predicts the flow velocity ``v(x_t, t | condition)`` over a normalised action chunk
``x_t[B, T, m]``. The condition is a small CNN embedding of the local occupancy map plus a vector
of robot features (see :func:`planners.learning.policy.condition_features`); both are fed, with a
sinusoidal time embedding, to every residual block of the UNet through FiLM (a per-channel scale
and bias).

Sized for one CPU thread: the default (widths 32/64/128, one residual block per level) has about
1.3 M parameters, a tenth of a millisecond per chunk at batch 64 under ONNX Runtime. See
``docs/learning.md`` for the measurements that chose it.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import ModelConfig

__all__ = ["FlowNet", "ModelConfig", "OneStepNet", "build_network", "parameter_count"]


def sinusoidal_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """``t[B] -> [B, dim]``: sin then cos at frequencies ``exp(-k ln(10^4) / (dim/2 - 1))``."""
    half = dim // 2
    k = torch.arange(half, dtype=t.dtype, device=t.device)
    freqs = torch.exp(-math.log(10000.0) * k / (half - 1))
    arg = t[:, None] * freqs[None, :]
    return torch.cat([torch.sin(arg), torch.cos(arg)], dim=-1)


class MapEncoder(nn.Module):
    """A small CNN: ``map[B, N, N]`` (-1 free / +1 wall) -> ``[B, embed_dim]``.

    Two stride-2 convolutions bring 20 x 20 to 5 x 5; the 5 x 5 feature map is flattened rather
    than pooled, so the embedding keeps where the walls are, not only how many there are.
    """

    def __init__(self, map_size: int, channels: tuple[int, int, int], embed_dim: int, groups: int):
        super().__init__()
        c1, c2, c3 = channels
        self.convs = nn.Sequential(
            nn.Conv2d(1, c1, 3, padding=1), nn.GroupNorm(min(groups, c1), c1), nn.SiLU(),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.GroupNorm(min(groups, c2), c2), nn.SiLU(),
            nn.Conv2d(c2, c3, 3, stride=2, padding=1), nn.GroupNorm(min(groups, c3), c3), nn.SiLU(),
        )
        side = math.ceil(math.ceil(map_size / 2) / 2)  # after two stride-2 convolutions
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c3 * side * side, embed_dim), nn.SiLU())

    def forward(self, local_map: torch.Tensor) -> torch.Tensor:
        return self.head(self.convs(local_map[:, None]))


class ConvBlock(nn.Module):
    """Conv1d -> GroupNorm -> SiLU."""

    def __init__(self, cin: int, cout: int, groups: int, kernel: int = 3):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(cin, cout, kernel, padding=kernel // 2),
                                   nn.GroupNorm(min(groups, cout), cout), nn.SiLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class FiLMResBlock(nn.Module):
    """Two conv blocks with a FiLM (scale, bias) from the condition between them, plus a skip."""

    def __init__(self, cin: int, cout: int, cond: int, groups: int):
        super().__init__()
        self.conv1 = ConvBlock(cin, cout, groups)
        self.conv2 = ConvBlock(cout, cout, groups)
        self.film = nn.Sequential(nn.SiLU(), nn.Linear(cond, 2 * cout))
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()
        self.cout = cout

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.conv1(x)
        scale, bias = self.film(cond)[:, :, None].chunk(2, dim=1)
        h = self.conv2((1.0 + scale) * h + bias)
        return h + self.skip(x)


class FlowNet(nn.Module):
    """Velocity network ``(x_t[B,T,m], t[B], map[B,N,N], cond[B,c]) -> v[B,T,m]``.

    A UNet over the time axis of the chunk: per level one FiLM residual block, then a stride-2
    convolution (except at the deepest level); one block in the middle; on the way up the skip
    of each level is concatenated, one block, then a transposed convolution back to the next
    finer level. Every block is conditioned on ``[time embedding, fused condition]``.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.horizon % (2 ** (len(cfg.widths) - 1)):
            raise ValueError(f"horizon {cfg.horizon} must be divisible by 2^{len(cfg.widths) - 1}")
        e = cfg.embed_dim
        self.map_encoder = MapEncoder(cfg.map_size, cfg.map_channels, e, cfg.groups)
        self.cond_mlp = nn.Sequential(nn.Linear(e + cfg.cond_dim, e), nn.SiLU(), nn.Linear(e, e))
        self.time_mlp = nn.Sequential(nn.Linear(e, e), nn.SiLU(), nn.Linear(e, e))
        film = 2 * e
        w = cfg.widths
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        cin = cfg.action_dim
        for i, c in enumerate(w):
            self.down.append(FiLMResBlock(cin, c, film, cfg.groups))
            if i < len(w) - 1:
                self.downsample.append(nn.Conv1d(c, c, 3, stride=2, padding=1))
            cin = c
        self.mid = FiLMResBlock(w[-1], w[-1], film, cfg.groups)
        self.up = nn.ModuleList()
        self.upsample = nn.ModuleList()
        for i in reversed(range(len(w))):
            self.up.append(FiLMResBlock(2 * w[i], w[i], film, cfg.groups))
            if i > 0:
                self.upsample.append(nn.ConvTranspose1d(w[i], w[i - 1], 4, stride=2, padding=1))
        self.out = nn.Sequential(ConvBlock(w[0], w[0], cfg.groups), nn.Conv1d(w[0], cfg.action_dim, 1))
        nn.init.zeros_(self.out[-1].weight)
        nn.init.zeros_(self.out[-1].bias)

    def forward(self, x: torch.Tensor, t: torch.Tensor, local_map: torch.Tensor,
                cond: torch.Tensor) -> torch.Tensor:
        cfg = self.cfg
        temb = self.time_mlp(sinusoidal_embedding(t * cfg.time_scale, cfg.embed_dim))
        c = self.cond_mlp(torch.cat([self.map_encoder(local_map), cond], dim=-1))
        film = torch.cat([temb, c], dim=-1)
        h = x.transpose(1, 2)
        skips = []
        for i, block in enumerate(self.down):
            h = block(h, film)
            skips.append(h)
            if i < len(self.downsample):
                h = self.downsample[i](h)
        h = self.mid(h, film)
        for j, block in enumerate(self.up):
            h = block(torch.cat([h, skips.pop()], dim=1), film)
            if j < len(self.upsample):
                h = self.upsample[j](h)
        return self.out(h).transpose(1, 2)


class OneStepNet(nn.Module):
    """A compact one-step policy with :class:`FlowNet`'s interface, distilled from a flow model.

    It maps the starting noise ``x[B, T, m]`` and the condition straight to the chunk the flow
    model would reach, ``x1 = MLP([map embedding, cond, x])``: a small map CNN (``map_channels``
    and ``embed_dim``, typically a quarter of the teacher's) and an MLP of ``student_layers``
    hidden layers of ``student_hidden`` units, about a twentieth of the UNet's multiply-adds.
    ``forward`` returns ``x1 - x``, the velocity of the single Euler step from ``t = 0`` that
    lands on ``x1``, so the sampler, the exported graph and its inputs are the same as for a
    flow model (``t`` is accepted and ignored; only ``euler_steps = 1`` is meaningful).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        e = cfg.embed_dim
        self.map_encoder = MapEncoder(cfg.map_size, cfg.map_channels, e, cfg.groups)
        width = e + cfg.cond_dim + cfg.horizon * cfg.action_dim
        layers: list[nn.Module] = []
        for _ in range(cfg.student_layers):
            layers += [nn.Linear(width, cfg.student_hidden), nn.SiLU()]
            width = cfg.student_hidden
        layers.append(nn.Linear(width, cfg.horizon * cfg.action_dim))
        self.mlp = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor, t: torch.Tensor, local_map: torch.Tensor,
                cond: torch.Tensor) -> torch.Tensor:
        B = x.shape[0]
        h = torch.cat([self.map_encoder(local_map), cond, x.reshape(B, -1)], dim=-1)
        x1 = self.mlp(h).reshape(x.shape)
        return x1 - x + 0.0 * t[:, None, None]  # t keeps its graph input; it does not change v


def build_network(cfg: ModelConfig) -> nn.Module:
    """The network of ``cfg.architecture``: :class:`FlowNet` or :class:`OneStepNet`."""
    return OneStepNet(cfg) if cfg.architecture == "one-step" else FlowNet(cfg)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
