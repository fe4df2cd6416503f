"""Conditional 1-D UNet over the trajectory (time as the sequence axis, joints as channels), with FiLM
residual blocks and a sinusoidal diffusion-step embedding — the Diffusion Policy architecture."""

from __future__ import annotations

import math

import torch
from torch import nn

from diffusion.config import ModelConfig


def step_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of integer steps ``t (B,)`` -> ``(B, dim)``."""
    half = dim // 2
    freq = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / (half - 1))
    a = t.float()[:, None] * freq[None]
    return torch.cat([a.sin(), a.cos()], dim=-1)


class ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length-preserving."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int):
        super().__init__(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish())


class FiLMResBlock(nn.Module):
    """Two conv blocks; the condition scales and shifts the first one's output per channel (FiLM)."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, cfg: ModelConfig):
        super().__init__()
        self.conv1 = ConvBlock(c_in, c_out, cfg.kernel, cfg.groups)
        self.conv2 = ConvBlock(c_out, c_out, cfg.kernel, cfg.groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(cond)[..., None].chunk(2, dim=1)
        h = self.conv1(x) * scale + shift
        return self.conv2(h) + self.skip(x)


class UNet1D(nn.Module):
    """``x (B, T, 7)``, ``t (B,)``, ``cond (B, cond_dim)`` -> ``(B, T, 7)`` (the seeder's clean estimate).

    T must be divisible by ``2 ** (len(unet_channels) - 1)`` (32 with three levels: 32 -> 16 -> 8).
    """

    def __init__(self, cfg: ModelConfig, cond_dim: int, dof: int = 7):
        super().__init__()
        self.cfg = cfg
        sd = cfg.step_dim
        self.step = nn.Sequential(nn.Linear(sd, 4 * sd), nn.Mish(), nn.Linear(4 * sd, sd))
        cd = sd + cond_dim
        chans = (dof,) + tuple(cfg.unet_channels)
        levels = list(zip(chans[:-1], chans[1:], strict=True))
        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(levels):
            last = i == len(levels) - 1
            self.down.append(nn.ModuleList([FiLMResBlock(a, b, cd, cfg), FiLMResBlock(b, b, cd, cfg),
                                            nn.Conv1d(b, b, 3, 2, 1) if not last else nn.Identity()]))
        c = chans[-1]
        self.mid = nn.ModuleList([FiLMResBlock(c, c, cd, cfg), FiLMResBlock(c, c, cd, cfg)])
        self.up = nn.ModuleList()
        for a, b in reversed(levels[1:]):
            self.up.append(nn.ModuleList([FiLMResBlock(2 * b, a, cd, cfg), FiLMResBlock(a, a, cd, cfg),
                                          nn.ConvTranspose1d(a, a, 4, 2, 1)]))
        c0 = cfg.unet_channels[0]
        self.out = nn.Sequential(ConvBlock(c0, c0, cfg.kernel, cfg.groups), nn.Conv1d(c0, dof, 1))
        self.factor = 2 ** (len(levels) - 1)

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        if x.dim() != 3 or x.shape[1] % self.factor:
            raise ValueError(f"expected trajectories (B, T, 7) with T divisible by {self.factor}, "
                             f"got {tuple(x.shape)}")
        g = torch.cat([self.step(step_embedding(t, self.cfg.step_dim)), cond], dim=-1)
        h = x.transpose(1, 2)
        skips = []
        for r1, r2, down in self.down:
            h = r2(r1(h, g), g)
            skips.append(h)
            h = down(h)
        for r in self.mid:
            h = r(h, g)
        for r1, r2, up in self.up:
            h = r2(r1(torch.cat([h, skips.pop()], dim=1), g), g)
            h = up(h)
        return self.out(h).transpose(1, 2)
