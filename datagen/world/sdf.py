"""Analytic signed distance to a scene's cuboids and cylinders, and the ``WorldSDF`` and ``Checker`` protocols.

Distances are exact (Euclidean) outside every primitive; inside, each primitive gives the exact
depth to its own surface, and the scene's value is the minimum over primitives (the union). The
point kernels are numba functions so the planning checker's fused kernel calls them directly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numba
import numpy as np

from datagen.robot.transforms import quat_to_matrix
from datagen.world.scene import Scene

if TYPE_CHECKING:
    from datagen.robot.model import Robot

BOX, CYLINDER = 0, 1


@runtime_checkable
class WorldSDF(Protocol):
    """Anything that answers signed distances: ``sdf(points (N, 3)) -> (d (N,), grad (N, 3))``,
    metres, negative inside, ``grad`` the unit gradient of ``d``. An ESDF from depth is one."""

    def sdf(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@runtime_checkable
class Checker(Protocol):
    """A collision model of one world: ``config_free(q (N, 7)) -> (N,)`` bool, True where no checked
    pair of bodies (link–obstacle, link–link) touches; joint limits are not its business. The planning
    checker (spheres, then its precise tier), the precise tier alone (:class:`~datagen.collision.hullcheck.HullChecker`,
    pybullet) and the ground truth (:class:`~datagen.collision.groundtruth.GroundTruthChecker`, FCL) are each one."""

    robot: Robot

    def config_free(self, q: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Primitives:
    """A scene packed for the kernels; ``n`` primitives.

    ``kind (n,)`` BOX or CYLINDER; ``center (n, 3)``; ``rot (n, 3, 3)`` primitive-to-base rotation;
    ``half (n, 3)`` half extents for boxes, ``(radius, half height, 0)`` for cylinders;
    ``bound (n,)`` radius of a ball about ``center`` containing the primitive (broad phase).
    """

    kind: np.ndarray
    center: np.ndarray
    rot: np.ndarray
    half: np.ndarray
    bound: np.ndarray

    @staticmethod
    def of(scene: Scene) -> Primitives:
        if not isinstance(scene, Scene):
            raise TypeError(f"expected a datagen.world.scene.Scene, got {type(scene).__name__}")
        half = np.concatenate([0.5 * scene.cuboid_dims.reshape(-1, 3),
                               np.stack([scene.cylinder_radii, 0.5 * scene.cylinder_heights,
                                         np.zeros(scene.n_cylinders)], -1).reshape(-1, 3)])
        center = np.concatenate([scene.cuboid_centers, scene.cylinder_centers]).reshape(-1, 3)
        quats = np.concatenate([scene.cuboid_quats, scene.cylinder_quats]).reshape(-1, 4)
        for name, arr in (("centres", center), ("sizes", half), ("quaternions", quats)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"scene primitive {name} must be finite")
        if np.any(half < 0):
            raise ValueError("scene primitive sizes must be non-negative")
        kind = np.array([BOX] * scene.n_cuboids + [CYLINDER] * scene.n_cylinders, dtype=np.int64)
        bound = np.linalg.norm(half, axis=1)  # (r, h/2, 0) for cylinders: also the corner distance
        with np.errstate(invalid="ignore", divide="ignore"):
            rot = quat_to_matrix(quats).reshape(-1, 3, 3)
        if not np.all(np.isfinite(rot)):
            raise ValueError("scene primitive quaternions must be non-zero")
        return Primitives(kind, np.ascontiguousarray(center), np.ascontiguousarray(rot),
                          np.ascontiguousarray(half), np.ascontiguousarray(bound))


@numba.njit(cache=True, inline="always")
def primitive_point_sdf(kind, center, rot, half, k, x, y, z):
    """Signed distance of point (x, y, z) to primitive ``k`` of the packed arrays and its unit gradient
    ``(d, gx, gy, gz)``, in the arrays' float type (float32 kernels stay float32).

    Written without data-dependent branches (selects only) so that loops over points vectorise."""
    F = center.dtype.type
    zero, one = F(0.0), F(1.0)
    dx, dy, dz = F(x) - center[k, 0], F(y) - center[k, 1], F(z) - center[k, 2]
    R = rot
    # local coordinates: R^T (p - c)
    px = R[k, 0, 0] * dx + R[k, 1, 0] * dy + R[k, 2, 0] * dz
    py = R[k, 0, 1] * dx + R[k, 1, 1] * dy + R[k, 2, 1] * dz
    pz = R[k, 0, 2] * dx + R[k, 1, 2] * dy + R[k, 2, 2] * dz
    sx, sy, sz = one if px >= zero else -one, one if py >= zero else -one, one if pz >= zero else -one
    if kind[k] == BOX:
        qx, qy, qz = abs(px) - half[k, 0], abs(py) - half[k, 1], abs(pz) - half[k, 2]
        ox, oy, oz = max(qx, zero), max(qy, zero), max(qz, zero)
        out = np.sqrt(ox * ox + oy * oy + oz * oz)
        inner = max(qx, max(qy, qz))  # > 0 exactly when out > 0
        outs = max(out, F(1e-30))  # the divisor where outside (any lane computes every branch)
        # inside: the face of the largest q (ties to x, then y), as the steepest direction
        ax = qx >= qy and qx >= qz
        ay = not ax and qy >= qz
        az = not ax and not ay
        outside = inner > zero
        d = out if outside else inner
        lx = sx * ox / outs if outside else (sx if ax else zero)
        ly = sy * oy / outs if outside else (sy if ay else zero)
        lz = sz * oz / outs if outside else (sz if az else zero)
    else:
        rho = np.sqrt(px * px + py * py)
        axis = rho > F(1e-12)  # on the axis every radial direction is steepest; pick x
        rhos = max(rho, F(1e-30))
        ux, uy = (px / rhos if axis else one), (py / rhos if axis else zero)
        a, b = rho - half[k, 0], abs(pz) - half[k, 1]
        oa, ob = max(a, zero), max(b, zero)
        out = np.sqrt(oa * oa + ob * ob)
        outs = max(out, F(1e-30))
        outside = a > zero or b > zero
        radial = a >= b
        d = out if outside else max(a, b)
        lx = ux * oa / outs if outside else (ux if radial else zero)
        ly = uy * oa / outs if outside else (uy if radial else zero)
        lz = sz * ob / outs if outside else (zero if radial else sz)
    gx = R[k, 0, 0] * lx + R[k, 0, 1] * ly + R[k, 0, 2] * lz
    gy = R[k, 1, 0] * lx + R[k, 1, 1] * ly + R[k, 1, 2] * lz
    gz = R[k, 2, 0] * lx + R[k, 2, 1] * ly + R[k, 2, 2] * lz
    return d, gx, gy, gz


@numba.njit(cache=True)
def scene_point_sdf(kind, center, rot, half, bound, x, y, z, cutoff):
    """Union SDF at (x, y, z) over the primitives -> (d, gx, gy, gz).

    Primitives whose bounding ball lies ``>= cutoff`` away (or farther than the best so far) are
    skipped; if none is nearer than ``cutoff``, returns ``(cutoff, 0, 0, 0)``.
    """
    best, bx, by, bz = cutoff, 0.0, 0.0, 0.0
    for k in range(len(kind)):
        ex, ey, ez = x - center[k, 0], y - center[k, 1], z - center[k, 2]
        if np.sqrt(ex * ex + ey * ey + ez * ez) - bound[k] >= best:
            continue  # the primitive's distance is at least this
        d, gx, gy, gz = primitive_point_sdf(kind, center, rot, half, k, x, y, z)
        if d < best:
            best, bx, by, bz = d, gx, gy, gz
    return best, bx, by, bz


@numba.njit(cache=True)
def _points_sdf(kind, center, rot, half, bound, points):
    n = points.shape[0]
    d = np.empty(n)
    g = np.zeros((n, 3))
    for i in range(n):
        d[i], g[i, 0], g[i, 1], g[i, 2] = scene_point_sdf(kind, center, rot, half, bound,
                                                          points[i, 0], points[i, 1], points[i, 2], np.inf)
    return d, g


def check_points(points: np.ndarray) -> np.ndarray:
    """Validate ``(N, 3)`` finite points; returns them as contiguous float64."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"expected points of shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or inf")
    return np.ascontiguousarray(p)


def primitive_sdf(scene: Scene | Primitives, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance of ``points (N, 3)`` to the scene's primitives -> ``d (N,)``, ``grad (N, 3)``.

    A scene without primitives gives ``d = inf`` and ``grad = 0``.
    """
    prims = scene if isinstance(scene, Primitives) else Primitives.of(scene)
    return _points_sdf(prims.kind, prims.center, prims.rot, prims.half, prims.bound, check_points(points))


class SceneSDF:
    """:class:`WorldSDF` of a scene's primitives (the analytic field behind the generic interface)."""

    def __init__(self, scene: Scene):
        self.primitives = Primitives.of(scene)

    def sdf(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return primitive_sdf(self.primitives, points)
