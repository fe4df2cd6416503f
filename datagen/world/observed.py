"""What a camera saw, with its error bound: surface samples, each with the patch of true surface its pixel imaged
about it, so the patches together cover every surface a view saw.

A planner that keeps its robot out of the patches keeps it out of the seen surfaces, whatever the
reconstruction between samples looks like; how large a patch must be is the observation's business
(:mod:`render.surface_bound` derives it from the pixel footprint and the depth quantisation). The
samples are binned in a regular grid (cells of ``CELL`` m, indices sorted by cell) for range queries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.world.sdf import check_points

CELL = 0.03  # m: bins of the range-query grid (about the search radius of one link sphere's band)


@dataclass(frozen=True)
class ObservedSurface:
    """``points (K, 3)`` [m] base frame, sorted by grid cell, each standing for a patch of surface: the
    convex hull of ``points`` and ``points + corners (K, 5, 3)`` [m], thickened by ``across (K,)`` [m] along the unit
    ``normal (K, 3)`` (zero rows: none) and by ``ball (K,)`` [m] in every direction. ``radius (K,)`` [m]
    is a ball about the sample that holds its patch.

    Grid: cell ``(i, j, k)`` spans ``origin + cell * [i, j, k] ... + cell``, ``dims (3,)`` cells per axis;
    its samples are ``points[start[c]:start[c + 1]]`` for ``c = (i * dims[1] + j) * dims[2] + k``.
    ``max_radius`` is ``radius.max()`` (0 when empty).
    """

    points: np.ndarray
    corners: np.ndarray
    normal: np.ndarray
    across: np.ndarray
    ball: np.ndarray
    radius: np.ndarray
    origin: np.ndarray
    cell: float
    dims: np.ndarray
    start: np.ndarray
    max_radius: float

    @staticmethod
    def of(points: np.ndarray, corners: np.ndarray, normal: np.ndarray, across: np.ndarray, ball: np.ndarray,
           cell: float = CELL) -> ObservedSurface:
        """Bin the patches (fields as in the class; finite, thicknesses non-negative)."""
        points = check_points(points)
        corners, normal = np.asarray(corners, np.float64), np.asarray(normal, np.float64)
        across, ball = (np.asarray(a, np.float64).reshape(-1) for a in (across, ball))
        K = len(points)
        if corners.ndim != 3 or corners.shape[0] != K or corners.shape[2] != 3 or normal.shape != (K, 3):
            raise ValueError(f"expected corners ({K}, C, 3) and normals ({K}, 3), got {corners.shape}, {normal.shape}")
        for name, a in (("across", across), ("ball", ball)):
            if a.shape != (K,) or np.any(~(a >= 0)) or not np.all(np.isfinite(a)):
                raise ValueError(f"expected {K} finite non-negative {name} thicknesses, got shape {a.shape}")
        if not (np.all(np.isfinite(corners)) and np.all(np.isfinite(normal))):
            raise ValueError("patch corners and normals must be finite")
        if not cell > 0:
            raise ValueError(f"cell must be positive, got {cell}")
        radius = np.linalg.norm(corners, axis=2).max(axis=1, initial=0.0) + across + ball
        if K == 0:
            return ObservedSurface(points, corners, normal, across, ball, radius, np.zeros(3), float(cell),
                                   np.ones(3, np.int64), np.zeros(2, np.int64), 0.0)
        origin = points.min(0)
        dims = np.floor((points.max(0) - origin) / cell).astype(np.int64) + 1
        ijk = np.minimum(((points - origin) / cell).astype(np.int64), dims - 1)
        key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        order = np.argsort(key, kind="stable")
        start = np.zeros(int(np.prod(dims)) + 1, np.int64)
        np.cumsum(np.bincount(key, minlength=int(np.prod(dims))), out=start[1:])
        sort = [np.ascontiguousarray(a[order]) for a in (points, corners, normal, across, ball, radius)]
        return ObservedSurface(*sort, origin, float(cell), dims, start, float(radius.max()))

    def __len__(self) -> int:
        return len(self.points)
