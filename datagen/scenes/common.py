"""Pieces shared by the scene families: ranges, yaw rotations, reference gripper frames, keep-outs.

Gripper orientations are those of MπNet's ``right_gripper`` frame (``panda_hand`` + 0.1 m along z,
rotated 180° about z): x, y, z columns of the rotation. Problems turn them into ``panda_hand`` poses.
"""

from __future__ import annotations

import numpy as np

from datagen.robot.transforms import matrix_to_quat, quat_to_matrix, rotation_about
from datagen.world.scene import Scene, TargetRegion

# Reference right_gripper orientations (rotation matrices, columns = gripper axes in the base frame).
# Pocket: fingers' approach axis z along +x (into a shelf in front of the robot), x pointing down.
POCKET_FRAME = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
# Top-down: z pointing down, x along +x.
TOP_DOWN_FRAME = rotation_about("x", np.pi)

# Nothing may come closer than this to the robot's base column (link0 and link1): a scene that
# does is degenerate (every configuration collides) and is redrawn.
BASE_KEEPOUT_RADIUS = 0.16  # m around the z axis: link0 reaches 0.154 m behind it
BASE_KEEPOUT_HEIGHT = (0.001, 0.40)  # m: tables at height 0 (top at z = 0) may pass under it


def uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    """One draw from U(bounds[0], bounds[1])."""
    return float(rng.uniform(bounds[0], bounds[1]))


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion ``(4,)`` wxyz of a rotation by ``yaw`` about z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def yaw_about(points: np.ndarray, pivot: np.ndarray, yaw: float) -> np.ndarray:
    """Rotate ``points (..., 3)`` by ``yaw`` about the vertical axis through ``pivot (3,)``."""
    R = rotation_about("z", yaw)
    return (np.asarray(points, float) - pivot) @ R.T + pivot


def region(center, dims, yaw: float, approach: str, frame: np.ndarray) -> TargetRegion:
    """A target box ``center (3,)``, ``dims (3,)`` yawed by ``yaw``; ``frame (3,3)`` its gripper frame."""
    return TargetRegion(center=np.asarray(center, float), dims=np.asarray(dims, float),
                        quat=yaw_quat(yaw), approach=approach, frame_quat=matrix_to_quat(frame))


def base_clearance(scene: Scene) -> float:
    """Smallest horizontal distance [m] from the robot's base axis (x = y = 0) to any primitive that
    reaches into the keep-out height band; ``inf`` if none does. Primitives must be z-aligned (only
    yawed), as in every family here."""
    lo, hi = BASE_KEEPOUT_HEIGHT
    best = np.inf
    if scene.n_cuboids:
        R = quat_to_matrix(scene.cuboid_quats)  # (K, 3, 3)
        half_z = 0.5 * scene.cuboid_dims[:, 2]
        in_band = (scene.cuboid_centers[:, 2] + half_z > lo) & (scene.cuboid_centers[:, 2] - half_z < hi)
        local = np.einsum("kji,kj->ki", R, -scene.cuboid_centers)[:, :2]  # the axis in each box frame
        gap = np.linalg.norm(np.maximum(np.abs(local) - 0.5 * scene.cuboid_dims[:, :2], 0.0), axis=-1)
        best = min(best, float(np.min(gap[in_band], initial=np.inf)))
    if scene.n_cylinders:
        half_z = 0.5 * scene.cylinder_heights
        in_band = (scene.cylinder_centers[:, 2] + half_z > lo) & (scene.cylinder_centers[:, 2] - half_z < hi)
        gap = np.maximum(np.linalg.norm(scene.cylinder_centers[:, :2], axis=-1) - scene.cylinder_radii, 0.0)
        best = min(best, float(np.min(gap[in_band], initial=np.inf)))
    return best
