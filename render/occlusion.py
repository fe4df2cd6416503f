"""Occluded space: what lies behind a surface a view saw, where no view saw free space.

A depth view tells more than where surfaces are: the ray of each pixel is free up to its return, and what
is behind the return is unknown. Planning as if unknown space were free (nvblox's convention) walks the
arm into the hidden half of what the camera saw (the back of a shelf, a box behind the one in front),
so a voxel centre is *occluded* when, in some view, it projects onto a pixel with a return and lies more
than ``gap`` behind it, and in no view it lies in front of a return by more than ``gap`` or on the ray of
a pixel without one. The gap leaves the seen surface itself to its error patches
(:mod:`render.surface_bound`); space outside every view's frustum stays free (there is nothing to say
about it). Balls the caller knows to be free are cleared whatever the views say (the benchmark's: the
robot where it stands, the hand where the query sends it: :func:`benchmark.observation.robot_balls`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

from datagen.world.types import View

GAP = 0.03  # m: two voxels of the default ESDF behind a return before space counts as occluded


def occluded(views: Sequence[View], origin: np.ndarray, voxel: float, shape: tuple[int, int, int],
             gap: float = GAP, free: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``(X, Y, Z)`` bool: the voxel centres ``origin + (i + 0.5) * voxel`` [m] that are occluded (module
    doc), except those inside the balls ``free = (centers (M, 3), radii (M,))`` [m]."""
    behind = np.zeros(shape, bool)
    seen_free = np.zeros(shape, bool)
    origin = np.asarray(origin, np.float64)
    for v in views:
        R, t = v.T_base_cam[:3, :3], v.T_base_cam[:3, 3]
        K = np.asarray(v.K, np.float64)
        _classify(np.ascontiguousarray(v.depth, np.float64), K[0, 0], K[1, 1], K[0, 2], K[1, 2],
                  np.ascontiguousarray(R.T), np.ascontiguousarray(-R.T @ t), origin, float(voxel), float(gap),
                  behind, seen_free)
    out = behind & ~seen_free
    if free is not None:
        centers, radii = (np.asarray(a, np.float64) for a in free)
        _carve(out, origin, float(voxel), np.ascontiguousarray(centers.reshape(-1, 3)),
               np.ascontiguousarray(radii.reshape(-1)))
    return out


@njit(cache=True)
def _classify(depth, fx, fy, cx, cy, R, t, origin, voxel, gap, behind, seen_free):
    """Mark, for one view (base -> camera ``R``, ``t``), the voxel centres behind a return and those seen free."""
    H, W = depth.shape
    nx, ny, nz = behind.shape
    for i in range(nx):
        x = origin[0] + (i + 0.5) * voxel
        for j in range(ny):
            y = origin[1] + (j + 0.5) * voxel
            for k in range(nz):
                z = origin[2] + (k + 0.5) * voxel
                pz = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
                if pz <= 0.0:
                    continue
                u = int(np.floor(fx * (R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]) / pz + cx + 0.5))
                v = int(np.floor(fy * (R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]) / pz + cy + 0.5))
                if u < 0 or u >= W or v < 0 or v >= H:
                    continue
                d = depth[v, u]
                if d <= 0.0 or pz < d - gap:
                    seen_free[i, j, k] = True
                elif pz > d + gap:
                    behind[i, j, k] = True


@njit(cache=True)
def _carve(mask, origin, voxel, centers, radii):
    """Clear the voxel centres of ``mask`` inside any ball."""
    nx, ny, nz = mask.shape
    for b in range(centers.shape[0]):
        r = radii[b]
        lo = np.floor((centers[b] - r - origin) / voxel - 0.5)
        hi = np.ceil((centers[b] + r - origin) / voxel - 0.5)
        for i in range(max(int(lo[0]), 0), min(int(hi[0]), nx - 1) + 1):
            dx = origin[0] + (i + 0.5) * voxel - centers[b, 0]
            for j in range(max(int(lo[1]), 0), min(int(hi[1]), ny - 1) + 1):
                dy = origin[1] + (j + 0.5) * voxel - centers[b, 1]
                for k in range(max(int(lo[2]), 0), min(int(hi[2]), nz - 1) + 1):
                    dz = origin[2] + (k + 0.5) * voxel - centers[b, 2]
                    if dx * dx + dy * dy + dz * dz <= r * r:
                        mask[i, j, k] = False
