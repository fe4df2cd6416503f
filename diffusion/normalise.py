"""Normalisation of the seeder's inputs and outputs (numpy, so it runs in the data path).

Joints map linearly from their limits to [-1, 1]. Positions (goal, depth points, camera) map by a fixed
workspace box around the robot, so a checkpoint does not depend on the statistics of one dataset.
Orientations enter as the first two columns of the rotation matrix (continuous, unlike quaternions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.robot.model import Robot
from datagen.robot.transforms import quat_to_matrix

PROBLEM_FEATURES = 16  # normalised start q (7) + goal position (3) + goal rotation 6-D (6)
CAMERA_FEATURES = 9  # camera position (3) + viewing direction z and image "down" y (6)
POINT_CLIP = 3.0  # normalised units: points further out carry no useful detail for the arm


@dataclass(frozen=True)
class Normalisation:
    """``lower, upper (7,)`` joint limits [rad]; ``center (3,)`` [m] and ``scale`` [m per unit] of the workspace."""

    lower: np.ndarray
    upper: np.ndarray
    center: np.ndarray
    scale: float

    @staticmethod
    def for_robot(robot: Robot) -> Normalisation:
        # The Panda reaches ~0.86 m from its shoulder at z = 0.33 m: this box holds its workspace in [-1, 1].
        return Normalisation(robot.limits.lower.copy(), robot.limits.upper.copy(),
                             np.array([0.3, 0.0, 0.4]), 0.9)

    def to_dict(self) -> dict:
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist(),
                "center": self.center.tolist(), "scale": float(self.scale)}

    @staticmethod
    def from_dict(d: dict) -> Normalisation:
        return Normalisation(np.asarray(d["lower"], float), np.asarray(d["upper"], float),
                             np.asarray(d["center"], float), float(d["scale"]))

    def q(self, q: np.ndarray) -> np.ndarray:
        """Joints ``(..., 7)`` [rad] -> ``(..., 7)`` in [-1, 1] at the limits."""
        q = _last(q, 7, "joint configurations")
        return (2.0 * (q - self.lower) / (self.upper - self.lower) - 1.0).astype(np.float32)

    def q_inv(self, x: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`q`: ``(..., 7)`` normalised -> ``(..., 7)`` [rad] (float64)."""
        x = _last(x, 7, "normalised joints")
        return self.lower + (x + 1.0) * 0.5 * (self.upper - self.lower)

    def points(self, p: np.ndarray) -> np.ndarray:
        """Base-frame positions ``(..., 3)`` [m] -> normalised ``(..., 3)``, clipped to ±POINT_CLIP."""
        p = _last(p, 3, "positions")
        return np.clip((p - self.center) / self.scale, -POINT_CLIP, POINT_CLIP).astype(np.float32)

    def problem(self, start_q: np.ndarray, goal_pose: np.ndarray) -> np.ndarray:
        """``start_q (B, 7)``, ``goal_pose (B, 7)`` xyz + wxyz -> ``(B, PROBLEM_FEATURES)`` float32."""
        start_q = _batch(start_q, 7, "start_q")
        goal_pose = _batch(goal_pose, 7, "goal_pose")
        if len(start_q) != len(goal_pose):
            raise ValueError(f"start_q and goal_pose batch sizes differ: {len(start_q)} vs {len(goal_pose)}")
        R = quat_to_matrix(goal_pose[:, 3:])
        return np.concatenate([self.q(start_q), self.points(goal_pose[:, :3]),
                               R[:, :, 0], R[:, :, 1]], axis=1).astype(np.float32)

    def camera(self, T_base_cam: np.ndarray) -> np.ndarray:
        """Camera poses ``(B, 4, 4)`` -> ``(B, CAMERA_FEATURES)`` float32: position, optical axis, image down."""
        T = np.asarray(T_base_cam, dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise ValueError(f"expected camera poses of shape (B, 4, 4), got {T.shape}")
        return np.concatenate([self.points(T[:, :3, 3]), T[:, :3, 2], T[:, :3, 1]], axis=1).astype(np.float32)


def depth_points(depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, size: int) -> np.ndarray:
    """Back-project depth images into the robot base frame on a ``size`` x ``size`` pixel grid.

    ``depth (B, H, W)`` metric z-depth [m] (0 = no return; uint16 is read as millimetres), ``K (B, 3, 3)``,
    ``T_base_cam (B, 4, 4)`` -> ``(points (B, size, size, 3) [m], valid (B, size, size) bool)``. The grid
    takes the centre pixel of each ``H/size`` block (no interpolation across depth edges).
    """
    depth = np.asarray(depth)
    if depth.ndim != 3:
        raise ValueError(f"expected depth images of shape (B, H, W), got {depth.shape}")
    B, H, W = depth.shape
    if H % size or W % size:
        raise ValueError(f"depth resolution {H}x{W} is not a multiple of the model's image_size {size}")
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_base_cam, dtype=np.float64)
    if K.shape != (B, 3, 3) or T.shape != (B, 4, 4):
        raise ValueError(f"expected K (B, 3, 3) and T_base_cam (B, 4, 4) for B={B}, got {K.shape}, {T.shape}")
    sy, sx = H // size, W // size
    v = np.arange(size) * sy + sy // 2
    u = np.arange(size) * sx + sx // 2
    z = depth[:, v][:, :, u].astype(np.float64)
    if np.issubdtype(depth.dtype, np.integer):
        z = z / 1000.0
    if not np.all(np.isfinite(z)):
        raise ValueError("depth images contain NaN or inf")
    valid = z > 0
    x = (u[None, None, :] - K[:, 0, 2, None, None]) / K[:, 0, 0, None, None] * z
    y = (v[None, :, None] - K[:, 1, 2, None, None]) / K[:, 1, 1, None, None] * z
    p_cam = np.stack([x, y, z], axis=-1)  # (B, S, S, 3)
    p = np.einsum("bij,bhwj->bhwi", T[:, :3, :3], p_cam) + T[:, None, None, :3, 3]
    return p, valid


def _last(a: np.ndarray, n: int, what: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != n:
        raise ValueError(f"expected {what} of shape (..., {n}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} contain NaN or inf")
    return a


def _batch(a: np.ndarray, n: int, what: str) -> np.ndarray:
    a = _last(a, n, what)
    if a.ndim != 2:
        raise ValueError(f"expected {what} of shape (B, {n}), got {a.shape}")
    return a
