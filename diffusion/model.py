"""The seeder network (encoders + conditional UNet) and the one place raw observations become its inputs."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from diffusion.config import ModelConfig
from diffusion.encoder import PointViT, ProblemEncoder
from diffusion.normalise import Normalisation, depth_points
from diffusion.unet import UNet1D


class SeederNet(nn.Module):
    """``encode(**inputs) -> cond (B, vit_dim + problem_dim)``; ``forward(x_t (B, 32, 7), t (B,), cond)`` -> the
    clean-trajectory estimate ``x0_hat (B, 32, 7)`` (normalised joints; see :mod:`diffusion.loss`)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.vit = PointViT(cfg)
        self.problem = ProblemEncoder(cfg)
        self.unet = UNet1D(cfg, cfg.vit_dim + cfg.problem_dim)

    def encode(self, points: torch.Tensor, valid: torch.Tensor, camera: torch.Tensor,
               problem: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.vit(points, valid, camera), self.problem(problem)], dim=-1)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.unet(x_t, t, cond)


def model_inputs(norm: Normalisation, cfg: ModelConfig, depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray,
                 start_q: np.ndarray, goal_pose: np.ndarray, device: torch.device | str = "cpu") -> dict:
    """Raw batch -> the keyword arguments of :meth:`SeederNet.encode`, on ``device``.

    ``depth (B, H, W)`` [m] or uint16 [mm], ``K (B, 3, 3)``, ``T_base_cam (B, 4, 4)``, ``start_q (B, 7)``,
    ``goal_pose (B, 7)`` xyz + wxyz of ``panda_hand`` in the base frame.
    """
    points, valid = depth_points(depth, K, T_base_cam, cfg.image_size)

    def put(a):
        return torch.from_numpy(np.ascontiguousarray(a)).to(device)

    return {"points": put(norm.points(points)), "valid": put(valid), "camera": put(norm.camera(T_base_cam)),
            "problem": put(norm.problem(start_q, goal_pose))}
