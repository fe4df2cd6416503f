"""A Euclidean signed distance field of the surfaces seen in depth views (a ``WorldSDF`` for planning).

Depth pixels are back-projected to base-frame points and binned into voxels (~1.5 cm) on a lattice
aligned to multiples of the voxel size; the grid spans the points inside ``workspace`` plus ``margin``.
A Euclidean distance transform gives, at each voxel centre, the distance to the nearest occupied
voxel centre (free voxels, positive) and, inside occupied regions, minus the distance to the
nearest free voxel less one voxel (so surface voxels read 0: the zero level runs through the
centres of the voxels the surface was seen in). From views, the space they occlude (behind a return,
seen free by no view: :mod:`render.occlusion`) counts as occupied too; what lies outside every view
counts as free, as nvblox treats unobserved space. Measured at 1.5 cm on the four scene families (surface
points alone): within 4 mm (median) of the exact distance in observed free space, a few mm conservative
on slanted surfaces (the voxel staircase sticks out).

The ESDF is the optimizer's smooth cost; validity near contact is decided against the views' samples
themselves, each with the patch of surface its pixel's error bound gives (``surface``,
:mod:`render.surface_bound`): the zero level of the grid is only good to about half a voxel.

Lookup is trilinear between voxel centres, with its analytic gradient. Outside the grid it adds the
distance to the grid's edge: continuous there, and since the grid covers every observed point plus
``margin``, such points are at least ``margin`` from any surface anyway.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from datagen.world.observed import ObservedSurface
from datagen.world.sdf import check_points
from datagen.world.types import View
from render.occlusion import occluded
from render.surface_bound import sample_patches

VOXEL = 0.015  # m
# Where planning happens: the box around the Panda's reach (≤ 1.15 m from its shoulder at z = 0.333,
# fingertips included, so down to z = -0.82: MotionBenchMaker's table_under_pick reaches below the base);
# surfaces beyond it cannot touch the robot and would only grow the grid.
WORKSPACE = (np.array([-1.15, -1.15, -0.82]), np.array([1.15, 1.15, 1.5]))
MAX_VOXELS = 40_000_000  # ~1 GB of working arrays
MARGIN = 0.1  # m of free space kept around the observed points (larger than any activation distance)
DEPTH = 0.5  # m: the grid, and with it the occluded space it holds, reaches this far behind a seen surface


@dataclass(frozen=True)
class ESDF:
    """Signed distances ``grid (X, Y, Z)`` float32 [m] at voxel centres ``origin + (i + 0.5) * voxel``.

    ``origin (3,)`` is the grid's lower corner. An empty grid (no surface observed) reads ``inf``
    everywhere with zero gradient, as :func:`datagen.world.sdf.primitive_sdf` does for an empty scene.
    ``surface``: the samples with their error patches when the ESDF was made from views; ``occluded``: then
    the distance to the space they occlude alone (None where they occlude none), which ``grid`` counts as
    occupied too.
    """

    origin: np.ndarray
    voxel: float
    grid: np.ndarray
    surface: ObservedSurface | None = None
    occluded: ESDF | None = None

    @staticmethod
    def from_views(views: Sequence[View], voxel: float = VOXEL, workspace=WORKSPACE, margin: float = MARGIN,
                   free: tuple[np.ndarray, np.ndarray] | None = None, occlusion: bool = True) -> ESDF:
        """The ESDF of every surface point seen by ``views`` (one or more, each with its own camera) and, with
        ``occlusion``, of the space they occlude (:mod:`render.occlusion`; ``occluded`` holds its distance
        alone) less the balls ``free = (centers (M, 3), radii (M,))`` [m] known to be free (the robot where it
        stands); without, unobserved space is free (nvblox's convention)."""
        if len(views) == 0:
            raise ValueError("ESDF.from_views needs at least one view")
        for i, v in enumerate(views):
            if np.ndim(v.depth) != 2 or not np.all(np.isfinite(v.depth)):
                raise ValueError(f"view {i}: expected a finite depth image (H, W), got shape {np.shape(v.depth)}")
        samples = [sample_patches(v.depth, v.K, v.T_base_cam) for v in views]
        points, *patch = (np.concatenate(a) for a in zip(*samples))
        eyes = np.concatenate([np.broadcast_to(v.T_base_cam[:3, 3], (len(s[0]), 3)) for v, s in zip(views, samples)])
        inside = np.all((points >= workspace[0]) & (points <= workspace[1]), axis=1)
        points, eyes = points[inside], eyes[inside]
        surface = ObservedSurface.of(points, *(a[inside] for a in patch))
        lattice = _lattice(points, voxel, workspace, margin, _behind(points, eyes) if occlusion else None)
        if lattice is None:
            return ESDF(np.asarray(workspace[0], float).copy(), float(voxel), np.zeros((0, 0, 0), np.float32),
                        surface)
        lo, occupied = lattice
        hidden = occluded(views, lo, voxel, occupied.shape, free=free) if occlusion else np.zeros_like(occupied)
        distance = _signed_distance(occupied | hidden, voxel)
        behind = ESDF(lo, float(voxel), _unsigned_distance(hidden, voxel)) if hidden.any() else None
        return ESDF(lo, float(voxel), distance, surface, behind)

    @staticmethod
    def from_points(points: np.ndarray, voxel: float = VOXEL, workspace=WORKSPACE,
                    margin: float = MARGIN) -> ESDF:
        """The ESDF of surface ``points (N, 3)`` in the base frame (those outside ``workspace`` are dropped)."""
        points = check_points(points)
        lattice = _lattice(points, voxel, workspace, margin)
        if lattice is None:
            return ESDF(np.asarray(workspace[0], float).copy(), float(voxel), np.zeros((0, 0, 0), np.float32))
        lo, occupied = lattice
        return ESDF(lo, float(voxel), _signed_distance(occupied, voxel))

    def sdf(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``d (N,)`` [m] and its gradient ``grad (N, 3)`` at base-frame ``points (N, 3)``."""
        points = check_points(points)
        if self.grid.size == 0:
            return np.full(len(points), np.inf), np.zeros_like(points)
        d = np.empty(len(points))
        grad = np.empty((len(points), 3))
        _trilinear(self.grid, np.asarray(self.origin, float), self.voxel, points, d, grad)
        return d, grad


@njit(cache=True)
def _lower_envelope(f, n, out, v, z):
    """Felzenszwalb–Huttenlocher 1-D pass: ``out[q] = min_p (q − p)² + f[p]`` over ``q, p < n``."""
    k = 0
    v[0] = 0
    z[0] = -np.inf
    z[1] = np.inf
    for q in range(1, n):
        s = (f[q] + q * q - f[v[k]] - v[k] * v[k]) / (2.0 * (q - v[k]))
        while s <= z[k]:
            k -= 1
            s = (f[q] + q * q - f[v[k]] - v[k] * v[k]) / (2.0 * (q - v[k]))
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = np.inf
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        out[q] = (q - v[k]) * (q - v[k]) + f[v[k]]


@njit(cache=True)
def _squared_edt(target):
    """Squared Euclidean distance, in voxels², from each voxel of ``target (X, Y, Z)`` bool to the nearest True one.

    Exact (the separable algorithm of Felzenszwalb & Huttenlocher; same result as scipy's
    ``distance_transform_edt(~target) ** 2``, 2–3× faster). ``target`` must hold at least one True.
    """
    nx, ny, nz = target.shape
    big = 1e12
    g = np.empty((nx, ny, nz))
    for i in range(nx):  # along z: exact 1-D distances by a forward and a backward sweep
        for j in range(ny):
            d = big
            for k in range(nz):
                d = 0.0 if target[i, j, k] else d + 1.0
                g[i, j, k] = d
            d = big
            for k in range(nz - 1, -1, -1):
                d = 0.0 if target[i, j, k] else d + 1.0
                g[i, j, k] = min(g[i, j, k], d) ** 2 if min(g[i, j, k], d) < big / 2 else big
    m = max(nx, ny, nz)
    f, out, z = np.empty(m), np.empty(m), np.empty(m + 1)
    v = np.empty(m, np.int64)
    for i in range(nx):  # then along y, then x, on the squared distances
        for k in range(nz):
            for j in range(ny):
                f[j] = g[i, j, k]
            _lower_envelope(f, ny, out, v, z)
            for j in range(ny):
                g[i, j, k] = out[j]
    for j in range(ny):
        for k in range(nz):
            for i in range(nx):
                f[i] = g[i, j, k]
            _lower_envelope(f, nx, out, v, z)
            for i in range(nx):
                g[i, j, k] = out[i]
    return g


def _behind(points: np.ndarray, eyes: np.ndarray, stride: int = 16) -> np.ndarray:
    """``(R, 3)`` [m]: every ``stride``-th of ``points (N, 3)``, pushed ``DEPTH`` farther along its ray from
    the camera at ``eyes (N, 3)``: the grid reaches this far behind what the views saw."""
    p, ray = points[::stride], points[::stride] - eyes[::stride]
    return p + DEPTH * ray / np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)


def _lattice(points: np.ndarray, voxel: float, workspace, margin: float,
             reach: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """``(origin (3,), occupied (X, Y, Z) bool)``: the grid over ``points (N, 3)`` inside ``workspace`` plus
    ``margin`` (and over ``reach (R, 3)``, within the workspace), its corner on a multiple of ``voxel``,
    with the voxels holding a point; None without points."""
    if not voxel > 0 or not margin >= voxel:
        raise ValueError(f"expected voxel > 0 and margin >= voxel, got voxel={voxel}, margin={margin}")
    lo_ws, hi_ws = (np.asarray(b, float) for b in workspace)
    points = points[np.all((points >= lo_ws) & (points <= hi_ws), axis=1)]
    if len(points) == 0:
        return None
    lo, hi = points.min(0) - margin, points.max(0) + margin
    if reach is not None and len(reach):
        lo = np.maximum(np.minimum(lo, reach.min(0)), np.minimum(lo, lo_ws))
        hi = np.minimum(np.maximum(hi, reach.max(0)), np.maximum(hi, hi_ws))
    lo = np.floor(lo / voxel) * voxel
    shape = np.maximum(np.ceil((hi - lo) / voxel).astype(int), 2)
    if np.prod(shape) > MAX_VOXELS:
        raise ValueError(f"ESDF grid of {tuple(shape)} voxels is too large (max {MAX_VOXELS}): "
                         f"use a larger voxel than {voxel} m or a smaller workspace")
    idx = np.minimum(((points - lo) / voxel).astype(int), shape - 1)
    occupied = np.zeros(shape, bool)
    occupied[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return lo, occupied


@njit(cache=True)
def _unsigned_distance(target, voxel):
    """``(X, Y, Z)`` float32 [m]: distance to the nearest True voxel centre of ``target`` (0 on them)."""
    out = np.sqrt(_squared_edt(target)).astype(np.float32)
    return out * np.float32(voxel)


@njit(cache=True)
def _signed_distance(occupied, voxel):
    """``(X, Y, Z)`` float32 [m]: distance to the nearest occupied voxel centre where free; where occupied,
    minus the distance to the nearest free voxel plus one voxel (surface voxels read 0)."""
    outside = _squared_edt(occupied)
    inside = _squared_edt(~occupied)
    out = np.empty(occupied.shape, np.float32)
    o, i, r, m = outside.ravel(), inside.ravel(), out.ravel(), occupied.ravel()
    for k in range(m.size):
        r[k] = (1.0 - np.sqrt(i[k]) if m[k] else np.sqrt(o[k])) * voxel
    return out


@njit(cache=True)
def _axis(x, origin, voxel, n):
    """Cell index, fraction in it, and distance beyond the grid of coordinate ``x`` on an axis of ``n`` centres."""
    f = (x - origin) / voxel - 0.5  # continuous voxel-centre coordinate
    fc = min(max(f, 0.0), n - 1.0)
    i = min(int(fc), n - 2)
    return i, fc - i, (f - fc) * voxel


@njit(cache=True)
def _trilinear(grid, origin, voxel, points, d, grad):
    """Fill ``d (N,)``, ``grad (N, 3)``: trilinear ``grid`` at ``points (N, 3)`` plus the distance beyond the grid."""
    nx, ny, nz = grid.shape
    for p in range(points.shape[0]):
        x, tx, ex = _axis(points[p, 0], origin[0], voxel, nx)
        y, ty, ey = _axis(points[p, 1], origin[1], voxel, ny)
        z, tz, ez = _axis(points[p, 2], origin[2], voxel, nz)
        v000, v001, v010, v011 = grid[x, y, z], grid[x, y, z + 1], grid[x, y + 1, z], grid[x, y + 1, z + 1]
        v100, v101 = grid[x + 1, y, z], grid[x + 1, y, z + 1]
        v110, v111 = grid[x + 1, y + 1, z], grid[x + 1, y + 1, z + 1]
        c00 = v000 + (v100 - v000) * tx
        c01 = v001 + (v101 - v001) * tx
        c10 = v010 + (v110 - v010) * tx
        c11 = v011 + (v111 - v011) * tx
        c0 = c00 + (c10 - c00) * ty
        c1 = c01 + (c11 - c01) * ty
        out = np.sqrt(ex * ex + ey * ey + ez * ez)
        d[p] = c0 + (c1 - c0) * tz + out
        # Along a clamped axis the grid term is constant and the outside term takes over.
        if ex != 0.0:
            grad[p, 0] = ex / out
        else:
            gx0 = (v100 - v000) + ((v110 - v010) - (v100 - v000)) * ty
            gx1 = (v101 - v001) + ((v111 - v011) - (v101 - v001)) * ty
            grad[p, 0] = (gx0 + (gx1 - gx0) * tz) / voxel
        grad[p, 1] = ey / out if ey != 0.0 else ((c10 - c00) * (1 - tz) + (c11 - c01) * tz) / voxel
        grad[p, 2] = ez / out if ez != 0.0 else (c1 - c0) / voxel
