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


VIEW_INPUTS = ("points", "valid", "camera")  # a decoded view: what the ViT reads
RAW_VIEW = ("depth", "K", "T_base_cam")


def view_inputs(norm: Normalisation, cfg: ModelConfig, depth: np.ndarray, K: np.ndarray,
                T_base_cam: np.ndarray) -> dict[str, np.ndarray]:
    """Decode a batch of views for the ViT (numpy: it runs in the data-loading workers).

    ``depth (B, H, W)`` [m] or uint16 [mm], ``K (B, 3, 3)``, ``T_base_cam (B, 4, 4)`` -> ``points (B, S, S, 3)``
    normalised float32, ``valid (B, S, S)`` bool and ``camera (B, CAMERA_FEATURES)`` float32 (S = image_size).
    """
    points, valid = depth_points(depth, K, T_base_cam, cfg.image_size)
    return {"points": norm.points(points), "valid": valid, "camera": norm.camera(T_base_cam)}


def decoded(norm: Normalisation, cfg: ModelConfig, batch: dict) -> dict:
    """``batch`` with its raw views (depth, K, T_base_cam) replaced by :func:`view_inputs`; a batch that is
    already decoded is returned as it is."""
    if all(k in batch for k in VIEW_INPUTS):
        return batch
    missing = [k for k in RAW_VIEW if k not in batch]
    if missing:
        raise KeyError(f"batch has neither decoded views {list(VIEW_INPUTS)} nor raw ones (lacks {missing})")
    out = {k: v for k, v in batch.items() if k not in RAW_VIEW}
    return {**out, **view_inputs(norm, cfg, *(batch[k] for k in RAW_VIEW))}


def model_inputs(norm: Normalisation, cfg: ModelConfig, depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray,
                 start_q: np.ndarray, goal_pose: np.ndarray, device: torch.device | str = "cpu") -> dict:
    """Raw batch -> the keyword arguments of :meth:`SeederNet.encode`, on ``device``.

    ``depth (B, H, W)`` [m] or uint16 [mm], ``K (B, 3, 3)``, ``T_base_cam (B, 4, 4)``, ``start_q (B, 7)``,
    ``goal_pose (B, 7)`` xyz + wxyz of ``panda_hand`` in the base frame.
    """
    return encoder_inputs(norm, view_inputs(norm, cfg, depth, K, T_base_cam), start_q, goal_pose, device)


def encoder_inputs(norm: Normalisation, views: dict, start_q: np.ndarray, goal_pose: np.ndarray,
                   device: torch.device | str = "cpu") -> dict:
    """Decoded ``views`` (:func:`view_inputs`) and a problem batch -> :meth:`SeederNet.encode`'s arguments."""

    def put(a):
        return torch.as_tensor(np.ascontiguousarray(a)).to(device)

    return {**{k: put(views[k]) for k in VIEW_INPUTS}, "problem": put(norm.problem(start_q, goal_pose))}
