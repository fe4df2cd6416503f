"""The robot as spheres: the planning checker's geometry, fitted to the collision meshes.

The model is package data (``datagen/data/spheres.json``) made by ``scripts/fit_spheres.py``, which
documents how it is fitted so that it contains every link's collision solid.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass

import numpy as np

from datagen.robot.model import Robot, check_q, default_robot

SPHERES_FILE = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "spheres.json")


@dataclass(frozen=True)
class SphereModel:
    """``M`` spheres fixed on robot links and the ``P`` sphere pairs checked for self-collision.

    ``link (M,)`` frame index (into ``Robot.frames``) of each sphere; ``center (M, 3)`` in that
    link's frame [m]; ``radius (M,)`` [m]; ``self_pairs (P, 2)`` sphere indices.
    """

    link: np.ndarray
    center: np.ndarray
    radius: np.ndarray
    self_pairs: np.ndarray

    def __post_init__(self):
        m = len(self.link)
        if self.center.shape != (m, 3) or self.radius.shape != (m,):
            raise ValueError(f"sphere model: expected link (M,), center (M, 3), radius (M,); got "
                             f"{self.link.shape}, {self.center.shape}, {self.radius.shape}")
        if self.self_pairs.ndim != 2 or self.self_pairs.shape[1] != 2:
            raise ValueError(f"sphere model: expected self_pairs (P, 2), got {self.self_pairs.shape}")
        if len(self.self_pairs) and (self.self_pairs.min() < 0 or self.self_pairs.max() >= m):
            raise ValueError(f"sphere model: self_pairs index outside 0..{m - 1}")
        if not np.all(np.isfinite(self.center)) or not np.all(self.radius > 0):
            raise ValueError("sphere model: centres must be finite and radii positive")


def load_spheres(robot: Robot | None = None, path: str | None = None) -> SphereModel:
    """The fitted sphere model of ``robot`` (default: the shared Panda), from ``path`` (default:
    the package data). Cached per (robot, path)."""
    return _load(robot or default_robot(), path or SPHERES_FILE)


@functools.lru_cache(maxsize=4)
def _load(robot: Robot, path: str) -> SphereModel:
    if not os.path.exists(path):
        raise FileNotFoundError(f"sphere model not found: {path} (make it with scripts/fit_spheres.py)")
    with open(path) as fh:
        data = json.load(fh)
    unknown = sorted(set(data["frames"]) - set(robot.names))
    if unknown:
        raise ValueError(f"{path}: frames {unknown} are not links of the robot")
    return SphereModel(
        link=np.array([robot.index[n] for n in data["frames"]], dtype=np.int64),
        center=np.array(data["center"], dtype=np.float64).reshape(-1, 3),
        radius=np.array(data["radius"], dtype=np.float64),
        self_pairs=np.array(data["self_pairs"], dtype=np.int64).reshape(-1, 2),
    )


def sphere_centers(robot: Robot, spheres: SphereModel, q: np.ndarray) -> np.ndarray:
    """Sphere centres in the base frame: ``q (..., 7)`` -> ``(..., M, 3)`` (numpy FK)."""
    return placed_centers(robot.fk(check_q(q)), spheres.link, spheres.center)


def placed_centers(frames: np.ndarray, link: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Centres ``center (M, 3)`` [m], each in its frame ``link (M,)``, placed by link frames ``frames (..., F, 4,
    4)`` -> ``(..., M, 3)`` in the base frame."""
    T = frames[..., link, :, :]  # (..., M, 4, 4)
    return np.einsum("...mij,mj->...mi", T[..., :3, :3], center) + T[..., :3, 3]
