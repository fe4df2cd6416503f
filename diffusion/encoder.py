"""Observation and problem encoders: a ViT over patches of base-frame depth points, plus the camera pose and
the normalised start + goal as extra conditioning."""

from __future__ import annotations

import torch
from torch import nn

from diffusion.config import ModelConfig
from diffusion.normalise import CAMERA_FEATURES, PROBLEM_FEATURES


class PointViT(nn.Module):
    """``points (B, S, S, 3)`` normalised, ``valid (B, S, S)``, ``camera (B, 9)`` -> class token ``(B, vit_dim)``.

    Each pixel carries its back-projected point and a validity flag (no depth return -> zeros, flag 0). The
    camera pose is projected linearly and added to the class token, as in the paper.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        n = (cfg.image_size // cfg.patch) ** 2
        self.patch_embed = nn.Linear(cfg.patch * cfg.patch * 4, cfg.vit_dim)
        self.cls = nn.Parameter(torch.zeros(1, 1, cfg.vit_dim))
        self.pos = nn.Parameter(torch.randn(1, n + 1, cfg.vit_dim) * 0.02)
        layer = nn.TransformerEncoderLayer(cfg.vit_dim, cfg.vit_heads, 4 * cfg.vit_dim, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, cfg.vit_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.vit_dim)
        self.camera = nn.Linear(CAMERA_FEATURES, cfg.vit_dim)

    def forward(self, points: torch.Tensor, valid: torch.Tensor, camera: torch.Tensor) -> torch.Tensor:
        S, P = self.cfg.image_size, self.cfg.patch
        B = points.shape[0]
        if points.shape != (B, S, S, 3) or valid.shape != (B, S, S) or camera.shape != (B, CAMERA_FEATURES):
            raise ValueError(f"expected points (B, {S}, {S}, 3), valid (B, {S}, {S}), camera (B, "
                             f"{CAMERA_FEATURES}); got {tuple(points.shape)}, {tuple(valid.shape)}, "
                             f"{tuple(camera.shape)}")
        x = torch.cat([points * valid[..., None], valid[..., None].to(points.dtype)], dim=-1)  # (B, S, S, 4)
        x = x.reshape(B, S // P, P, S // P, P, 4).permute(0, 1, 3, 2, 4, 5).reshape(B, (S // P) ** 2, P * P * 4)
        x = torch.cat([self.cls.expand(B, -1, -1), self.patch_embed(x)], dim=1) + self.pos
        x = self.norm(self.blocks(x))
        return x[:, 0] + self.camera(camera)


class ProblemEncoder(nn.Module):
    """``problem (B, 16)`` normalised start + goal pose features -> ``(B, problem_dim)``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(PROBLEM_FEATURES, 4 * cfg.problem_dim), nn.Mish(),
                                 nn.Linear(4 * cfg.problem_dim, cfg.problem_dim))

    def forward(self, problem: torch.Tensor) -> torch.Tensor:
        if problem.dim() != 2 or problem.shape[1] != PROBLEM_FEATURES:
            raise ValueError(f"expected problem features (B, {PROBLEM_FEATURES}), got {tuple(problem.shape)}")
        return self.net(problem)
