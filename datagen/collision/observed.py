"""The precise tier in depth mode: the links' convex hulls against the patches of an observed surface
(:class:`~datagen.world.observed.ObservedSurface`), so what it calls free is free for every surface
point the views saw, however the reconstruction between the samples looks.

A patch ``D`` (sample ``p``, support ``h`` about it) is clear of a link by at least
``max_f (n_f · p − b_f − h(−n_f))``: each face plane of the link's convex hull bounds the hull, and the
patch lies that far beyond it; where that does not clear it, the gap between the two along the patch's
own normal, or along the directions of Gilbert's minimum-norm iteration on the two (the core of GJK),
may: any axis's gap bounds the distance from below, and the iteration's gaps converge on the distance.
The bound is exact where a face of either is nearest and smaller near the hull's edges and corners
(conservative).
The robot's spheres cover its links, so a patch whose bounding ball (radius ``ε``) is farther than
``r + ε + d`` from every sphere of a link is more than ``d`` from it: the spheres are the broad phase,
on a grid of the samples. Self pairs are the mesh tier's (link hulls in pybullet, an empty scene).
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from datagen.collision.hullcheck import MARGIN, REACH, HullChecker
from datagen.robot.model import Robot, check_q, default_robot
from datagen.robot.spheres import load_spheres, placed_centers
from datagen.world.observed import ObservedSurface
from datagen.world.scene import Scene
from datagen.world.sdf import WorldSDF

GILBERT_STEPS = 32  # at most; it stops when its gap is within 1 µm of its point's norm


class ObservedChecker:
    """``config_free(q (N, 7)) -> (N,)`` bool and ``distances(q) -> (world (N,), self (N,))`` [m]: the
    world distance is a lower bound of the links' distance to the seen surface (see the module doc), and
    with ``occluded`` (a WorldSDF of the space the views occlude) no more than the spheres' clearance to it."""

    robot: Robot
    name = "link hulls against the observed surface"

    def __init__(self, surface: ObservedSurface, robot: Robot | None = None, margin: float = MARGIN,
                 occluded: WorldSDF | None = None):
        if not isinstance(surface, ObservedSurface):
            raise TypeError(f"expected a datagen.world.observed.ObservedSurface, got {type(surface).__name__}")
        self.surface, self.robot, self.occluded = surface, robot or default_robot(), occluded
        self.margin = float(margin)
        self._self = HullChecker(Scene.from_primitives("empty"), self.robot, margin)
        spheres = load_spheres(self.robot)
        moving = self.robot.moved_by[spheres.link].any(axis=1)  # the base rests on its mount
        self._spheres = (spheres.link[moving], spheres.center[moving], spheres.radius[moving])
        self._hull = hull_geometry(self.robot)
        start = self._hull[0]
        if np.any(start[self._spheres[0] + 1] == start[self._spheres[0]]):
            raise ValueError("sphere model: a moving sphere sits on a link without a collision mesh")

    def _world(self, q: np.ndarray, limit: float) -> np.ndarray:
        s = self.surface
        out = np.empty(len(q))
        if len(q):
            frames = np.ascontiguousarray(self.robot.fk(q))
            _observed_distance(frames, *self._spheres, *self._hull, s.points, s.corners, s.normal, s.across,
                               s.ball, s.radius, s.origin, s.cell, s.dims, s.start, s.max_radius, float(limit), out)
            if self.occluded is not None:
                link, center, radius = self._spheres
                centers = placed_centers(frames, link, center)
                np.minimum(out, occluded_clearance(self.occluded, centers, radius), out=out)
        return out

    def distances(self, q: np.ndarray, limit: float = REACH) -> tuple[np.ndarray, np.ndarray]:
        """Smallest distance [m] to the seen surface (a lower bound, see the class) and of the self pairs,
        each capped at ``limit``: ``q (N, 7)`` -> ``(N,)``, ``(N,)``."""
        q = check_q(q, batch=True)
        return self._world(q, float(limit)), self._self.distances(q, limit)[1]

    def config_free(self, q: np.ndarray, margin: float | None = None) -> np.ndarray:
        """``q (N, 7)`` -> ``(N,)`` bool: every link farther than ``margin`` [m] (default ``self.margin``)
        from every patch of the surface, and the self pairs apart (joint limits not checked)."""
        q = check_q(q, batch=True)
        margin = self.margin if margin is None else float(margin)
        ok = self._world(q, margin + 1e-4) > margin
        ok[ok] = self._self.config_free(q[ok], margin)
        return ok


@functools.lru_cache(maxsize=4)
def hull_geometry(robot: Robot) -> tuple[np.ndarray, ...]:
    """The convex hull of every collision link, link frame: ``plane_start (F + 1,)`` (frame f's face planes
    are rows ``plane_start[f]:plane_start[f + 1]``; frames without a mesh have none), outward unit normals
    ``normal (P, 3)`` and offsets ``offset (P,)`` [m], so ``normal · x − offset`` is the signed distance of
    ``x`` to a face's plane (coplanar faces merged); ``vertex_start (F + 1,)`` and ``vertices (V, 3)`` [m]."""
    links = {int(i) for i in robot.collision_links()}
    planes, vertices = [], []
    for f in range(len(robot.frames)):
        if f not in links:
            planes.append(np.zeros((0, 4)))
            vertices.append(np.zeros((0, 3)))
            continue
        hull = robot.collision_meshes[f].convex_hull
        n = np.asarray(hull.face_normals, float)
        b = np.einsum("ij,ij->i", n, np.asarray(hull.vertices, float)[hull.faces[:, 0]])
        planes.append(np.unique(np.round(np.column_stack([n, b]), 9), axis=0))
        vertices.append(np.asarray(hull.vertices, float))
    plane_start = np.concatenate([[0], np.cumsum([len(p) for p in planes])]).astype(np.int64)
    vertex_start = np.concatenate([[0], np.cumsum([len(v) for v in vertices])]).astype(np.int64)
    plane = np.concatenate(planes)
    return (plane_start, np.ascontiguousarray(plane[:, :3]), np.ascontiguousarray(plane[:, 3]), vertex_start,
            np.ascontiguousarray(np.concatenate(vertices)))


@numba.njit(cache=True)
def _observed_distance(T, sphere_link, sphere_center, sphere_radius, plane_start, normal, offset, vertex_start,
                       vertices, points, corners, patch_normal, across, ball, radius, origin, cell, dims,
                       start, max_radius, limit, out):
    """Fill ``out (N,)``: per configuration (link frames ``T (N, F, 4, 4)``), the smallest separation of a
    link's hull from a patch in reach of the link's spheres, capped at ``limit``: the largest gap along the
    hull's face normals, ``max_f (n_f · p − b_f − h(−n_f))`` with ``h`` the patch's support about its sample
    (corners, thickness along its normal, ball), and, where that is not enough, along the patch's normal."""
    nc = corners.shape[1]
    local = np.empty((nc + 1, 3))
    lo, hi = np.empty(3, np.int64), np.empty(3, np.int64)
    for n in range(T.shape[0]):
        best = limit
        for m in range(sphere_link.shape[0]):
            f = sphere_link[m]
            R = np.ascontiguousarray(T[n, f, :3, :3])
            t = T[n, f, :3, 3]
            c = R @ sphere_center[m] + t
            if not _cell_range(c, sphere_radius[m] + max_radius + best, origin, cell, dims, lo, hi):
                continue
            for i in range(lo[0], hi[0] + 1):
                for j in range(lo[1], hi[1] + 1):
                    for k in range(lo[2], hi[2] + 1):
                        key = (i * dims[1] + j) * dims[2] + k
                        for s in range(start[key], start[key + 1]):
                            dx = points[s, 0] - c[0]
                            dy = points[s, 1] - c[1]
                            dz = points[s, 2] - c[2]
                            near = sphere_radius[m] + radius[s] + best
                            if dx * dx + dy * dy + dz * dz >= near * near:
                                continue
                            # the sample and its normal in the link frame: R^T (p - t), R^T n
                            px, py, pz = points[s, 0] - t[0], points[s, 1] - t[1], points[s, 2] - t[2]
                            lx = R[0, 0] * px + R[1, 0] * py + R[2, 0] * pz
                            ly = R[0, 1] * px + R[1, 1] * py + R[2, 1] * pz
                            lz = R[0, 2] * px + R[1, 2] * py + R[2, 2] * pz
                            for a in range(nc + 1):  # the patch's normal and corners in the link frame: R^T x
                                g = patch_normal[s] if a == 0 else corners[s, a - 1]
                                for b in range(3):
                                    local[a, b] = R[0, b] * g[0] + R[1, b] * g[1] + R[2, b] * g[2]
                            h = -np.inf
                            for e in range(plane_start[f], plane_start[f + 1]):
                                ex, ey, ez = normal[e, 0], normal[e, 1], normal[e, 2]
                                low = 0.0  # the patch's lowest corner along the plane's normal
                                for a in range(1, nc + 1):
                                    low = min(low, ex * local[a, 0] + ey * local[a, 1] + ez * local[a, 2])
                                thick = abs(ex * local[0, 0] + ey * local[0, 1] + ez * local[0, 2])
                                v = ex * lx + ey * ly + ez * lz - offset[e] + low - across[s] * thick - ball[s]
                                if v > h:
                                    h = v
                                    if h >= best:  # the max only grows: this patch cannot lower best
                                        break
                            if h < best:
                                h = max(h, _more_axes(local, lx, ly, lz, across[s], ball[s], vertices,
                                                      vertex_start[f], vertex_start[f + 1], best))
                            if h < best:
                                best = h
        out[n] = best


@numba.njit(cache=True)
def _cell_range(c, reach, origin, cell, dims, lo, hi):
    """Fill ``lo (3,)``, ``hi (3,)`` with the grid cells (inclusive, clipped to ``dims``) of the box of
    half side ``reach`` [m] about ``c (3,)``; False when it misses the grid."""
    for a in range(3):
        lo[a] = max(int(np.floor((c[a] - reach - origin[a]) / cell)), 0)
        hi[a] = min(int(np.floor((c[a] + reach - origin[a]) / cell)), dims[a] - 1)
        if lo[a] > hi[a]:
            return False
    return True


@numba.njit(cache=True)
def _axis_gap(gx, gy, gz, local, lx, ly, lz, across, ball, vertices, v0, v1):
    """The gap along the unit axis ``(gx, gy, gz)`` between a patch (sample ``(lx, ly, lz)``, normal
    ``local[0]`` and corners ``local[1:]``, link frame) and the hull ``vertices[v0:v1]`` (negative: they
    overlap along it)."""
    mid = gx * lx + gy * ly + gz * lz
    lo, hi = 0.0, 0.0
    for a in range(1, local.shape[0]):
        c = gx * local[a, 0] + gy * local[a, 1] + gz * local[a, 2]
        lo, hi = min(lo, c), max(hi, c)
    thick = across * abs(gx * local[0, 0] + gy * local[0, 1] + gz * local[0, 2]) + ball
    lo, hi = mid + lo - thick, mid + hi + thick
    vlo, vhi = np.inf, -np.inf
    for k in range(v0, v1):
        c = gx * vertices[k, 0] + gy * vertices[k, 1] + gz * vertices[k, 2]
        vlo, vhi = min(vlo, c), max(vhi, c)
    return max(lo - vhi, vlo - hi)


@numba.njit(cache=True)
def _more_axes(local, lx, ly, lz, across, ball, vertices, v0, v1, best):
    """The largest gap between a patch and a hull (as :func:`_axis_gap`) along the patch's normal and along
    the directions of Gilbert's minimum-norm iteration on their Minkowski difference (the core of GJK:
    each step's direction separates them by a lower bound of their distance, and the steps converge on
    the distance itself); stops once a gap reaches ``best``."""
    h = _axis_gap(local[0, 0], local[0, 1], local[0, 2], local, lx, ly, lz, across, ball, vertices, v0, v1)
    if h >= best:
        return h
    # x: a point of hull - patch, the patch's points being the sample and the sample plus each corner
    xx, xy, xz = vertices[v0, 0] - lx, vertices[v0, 1] - ly, vertices[v0, 2] - lz
    for _ in range(GILBERT_STEPS):
        size = np.sqrt(xx * xx + xy * xy + xz * xz)
        if size < 1e-12:
            return h  # the cores overlap
        ux, uy, uz = xx / size, xy / size, xz / size
        amin, ka = np.inf, v0
        for k in range(v0, v1):
            c = ux * vertices[k, 0] + uy * vertices[k, 1] + uz * vertices[k, 2]
            if c < amin:
                amin, ka = c, k
        bmax, kb = 0.0, 0
        for a in range(1, local.shape[0]):
            c = ux * local[a, 0] + uy * local[a, 1] + uz * local[a, 2]
            if c > bmax:
                bmax, kb = c, a
        core = amin - (ux * lx + uy * ly + uz * lz) - bmax
        thick = across * abs(ux * local[0, 0] + uy * local[0, 1] + uz * local[0, 2]) + ball
        h = max(h, core - thick)
        if h >= best or size - core < 1e-6:
            break
        sx, sy, sz = vertices[ka, 0] - lx, vertices[ka, 1] - ly, vertices[ka, 2] - lz
        if kb > 0:
            sx, sy, sz = sx - local[kb, 0], sy - local[kb, 1], sz - local[kb, 2]
        dx, dy, dz = sx - xx, sy - xy, sz - xz
        dd = dx * dx + dy * dy + dz * dz
        if dd < 1e-24:
            break
        step = min(1.0, max(0.0, -(xx * dx + xy * dy + xz * dz) / dd))
        xx, xy, xz = xx + step * dx, xy + step * dy, xz + step * dz
    return h


def occluded_clearance(occluded: WorldSDF, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """``(N,)`` [m]: per configuration, the smallest gap between spheres ``centers (N, M, 3)`` (radii ``(M,)``)
    and the occluded space whose distance ``occluded`` gives (:mod:`render.occlusion`: behind what a view
    saw, known to a voxel, a prior and not a bound; spheres, not hulls, since it is no finer)."""
    N, M, _ = centers.shape
    if N * M == 0:
        return np.full(N, np.inf)
    d, _ = occluded.sdf(np.ascontiguousarray(centers.reshape(-1, 3), np.float64))
    return (d.reshape(N, M) - radii).min(axis=1)


def sphere_clearance(surface: ObservedSurface, centers: np.ndarray, radii: np.ndarray, cap: float,
                     stop: float = -np.inf) -> np.ndarray:
    """``(N,)`` [m]: per configuration, the smallest gap between spheres ``centers (N, M, 3)`` (radii
    ``(M,)``) and the balls that hold the surface's patches, capped at ``cap``: where it is positive no
    sphere touches a patch (the spheres' tier of a depth-mode planning checker). A configuration's scan
    ends once its gap is below ``stop`` (the value returned is then only known to be below it)."""
    out = np.empty(len(centers))
    s = surface
    _sphere_gap(np.ascontiguousarray(centers, np.float64), np.ascontiguousarray(radii, np.float64), s.points,
                s.radius, s.origin, s.cell, s.dims, s.start, s.max_radius, float(cap), float(stop), out)
    return out


@numba.njit(cache=True)
def _sphere_gap(centers, radii, points, radius, origin, cell, dims, start, max_radius, cap, stop, out):
    lo, hi = np.empty(3, np.int64), np.empty(3, np.int64)
    for n in range(centers.shape[0]):
        best = cap
        for m in range(centers.shape[1]):
            if best < stop:
                break
            c = centers[n, m]
            if not _cell_range(c, radii[m] + max_radius + best, origin, cell, dims, lo, hi):
                continue
            for i in range(lo[0], hi[0] + 1):
                for j in range(lo[1], hi[1] + 1):
                    for k in range(lo[2], hi[2] + 1):
                        key = (i * dims[1] + j) * dims[2] + k
                        for s in range(start[key], start[key + 1]):
                            dx, dy, dz = points[s, 0] - c[0], points[s, 1] - c[1], points[s, 2] - c[2]
                            near = radii[m] + radius[s] + best
                            d2 = dx * dx + dy * dy + dz * dz
                            if d2 < near * near:
                                best = np.sqrt(d2) - radii[m] - radius[s]
        out[n] = best
