"""The precise tier of the planning model: each link's convex hull against the scene's exact primitives
and the checked self pairs, in pybullet; for a world known only as an SDF (an ESDF from depth), points
on the hulls against that SDF.

The spheres of :mod:`datagen.collision.planning` bulge 1–2.5 cm out of the links, so near contact they call free
configurations colliding. This checker decides validity there (the planning checker asks it only about
configurations the spheres flag). It uses pybullet's GJK/EPA on convex hull shapes, an engine apart
from the ground truth's FCL, so the benchmark never scores a planner with its own checker.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass

import numpy as np

from datagen.robot.model import Robot, check_q, default_robot
from datagen.robot.transforms import matrix_to_quat
from datagen.world.scene import Scene

MARGIN = 2e-4  # m: a configuration closer than this to contact counts as colliding (twice TOLERANCE)
SPACING = 0.02  # m: surface points against an SDF, at the ESDF's own resolution (voxel 1.5 cm)
TOLERANCE = 1e-4  # m: GJK/EPA distances here and FCL's differ by up to 0.04 mm (tests/test_hullcheck.py)
REACH = 0.02  # m: distances are capped here by default (farther pairs are not looked at)


class HullChecker:
    """``config_free(q (N, 7)) -> (N,)`` bool and ``distances(q) -> (world (N,), self (N,))`` [m] for one scene.

    The link hulls live in one pybullet DIRECT client per thread and robot (:func:`_robot_bodies`: making
    the hull shapes is the expensive part); each checker adds a body per primitive and removes them on
    :meth:`close`. Checkers sharing a client never see each other: every query names its pair. Links no
    joint moves are not tested against the world (the base rests on a mount); link pairs are those of the
    ground truth's self-collision list.
    """

    robot: Robot
    name = "link hulls"

    def __init__(self, scene: Scene, robot: Robot | None = None, margin: float = MARGIN):
        from datagen.collision.groundtruth import self_collision_pairs

        if not isinstance(scene, Scene):
            raise TypeError(f"expected a datagen.world.scene.Scene, got {type(scene).__name__}")
        self.robot = robot or default_robot()
        self.margin = float(margin)
        self._pb, self._client, links, self._ball_c, self._ball_r = _robot_bodies(self.robot)
        pb, c = self._pb, self._client
        self.links = np.array(self.robot.collision_links())
        obstacles = [_body(pb, c, pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(0.5 * np.asarray(b.dims)).tolist(),
                                                          physicsClientId=c), b.center, b.quat)
                     for b in scene.cuboids()]
        obstacles += [_body(pb, c, pb.createCollisionShape(pb.GEOM_CYLINDER, radius=float(b.radius),
                                                           height=float(b.height), physicsClientId=c), b.center, b.quat)
                      for b in scene.cylinders()]
        self._obstacles = obstacles
        world = np.flatnonzero(self.robot.moved_by[self.links].any(axis=1))
        pairs = [(int(s), len(links) + k) for s in world for k in range(len(obstacles))]
        pairs += [(int(a), int(b)) for a, b in self_collision_pairs(self.robot)]
        self._pairs = np.array(pairs, dtype=int).reshape(-1, 2)  # rows into bodies; b >= L: an obstacle
        self._is_self = self._pairs[:, 1] < len(links)
        self._bodies = links + obstacles
        box = [pb.getAABB(o, physicsClientId=c) for o in obstacles]
        self._obstacle_box = np.array(box, float).reshape(-1, 2, 3)
        self._links = links

    def close(self) -> None:
        """Remove this checker's primitives from the shared client."""
        if self._obstacles and self._pb.isConnected(self._client):
            for body in self._obstacles:
                self._pb.removeBody(body, physicsClientId=self._client)
        self._obstacles = []

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may be gone already
            pass

    def distances(self, q: np.ndarray, limit: float = REACH) -> tuple[np.ndarray, np.ndarray]:
        """Smallest distance [m] of the world pairs and of the self pairs (negative: penetration), each
        capped at ``limit``: ``q (N, 7)`` -> ``(N,)``, ``(N,)``."""
        return self._scan(check_q(q, batch=True), float(limit), stop_at=None)

    def _gaps(self, frames: np.ndarray) -> np.ndarray:
        """Lower bounds of every checked pair's distance from the links' balls: ``frames (N, L, 4, 4)`` ->
        ``(N, P)`` [m]."""
        c = (frames[..., :3, :3] @ self._ball_c[:, :, None])[..., 0] + frames[..., :3, 3]  # (N, L, 3)
        a, b = self._pairs.T
        gap = np.empty((len(frames), len(a)))
        own, world = self._is_self, ~self._is_self
        gap[:, own] = (np.linalg.norm(c[:, a[own]] - c[:, b[own]], axis=-1)
                       - self._ball_r[a[own]] - self._ball_r[b[own]])
        box = self._obstacle_box[b[world] - len(self._links)]  # (Pw, 2, 3)
        ca = c[:, a[world]]
        outside = np.maximum(0.0, np.maximum(box[:, 0] - ca, ca - box[:, 1]))
        gap[:, world] = np.linalg.norm(outside, axis=-1) - self._ball_r[a[world]]
        return gap

    def _scan(self, q: np.ndarray, limit: float, stop_at: float | None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`distances`; with ``stop_at``, a configuration's scan ends at its first pair that close
        (enough to decide :meth:`config_free`; the other kind's value may then be too high).

        Pairs whose bounding balls are farther apart than ``limit`` are skipped; the rest get pybullet's
        exact closest points, nearest candidates first (``getClosestPoints``: the contact points of
        ``performCollisionDetection`` miss pairs a few mm apart)."""
        pb, c, bodies, n_links = self._pb, self._client, self._bodies, len(self._links)
        out = np.full((2, len(q)), limit)
        frames = self.robot.fk(q)[:, self.links]
        gaps = self._gaps(frames)
        near = gaps < limit
        todo = np.flatnonzero(near.any(axis=1))
        # per configuration: candidate pairs nearest first, as Python lists (the loop below is per call)
        order = np.argsort(np.where(near[todo], gaps[todo], np.inf), axis=1).tolist()
        count = near[todo].sum(axis=1).tolist()
        pos = frames[todo][..., :3, 3].tolist()
        quat = matrix_to_quat(frames[todo][..., :3, :3])[..., [1, 2, 3, 0]].tolist()
        pairs, kinds = self._pairs.tolist(), self._is_self.astype(int).tolist()
        for k, n in enumerate(todo.tolist()):
            placed = set()
            for i in order[k][: count[k]]:
                for s in pairs[i]:
                    if s < n_links and s not in placed:
                        pb.resetBasePositionAndOrientation(bodies[s], pos[k][s], quat[k][s], physicsClientId=c)
                        placed.add(s)
                pts = pb.getClosestPoints(bodies[pairs[i][0]], bodies[pairs[i][1]], distance=limit, physicsClientId=c)
                d = min((p[8] for p in pts), default=limit)
                if d < out[kinds[i], n]:
                    out[kinds[i], n] = d
                if stop_at is not None and d <= stop_at:
                    break
        return out[0], out[1]

    def config_free(self, q: np.ndarray, margin: float | None = None) -> np.ndarray:
        """``q (N, 7)`` -> ``(N,)`` bool: every checked pair farther apart than ``margin`` [m] (default
        ``self.margin``). Joint limits are not checked."""
        margin = self.margin if margin is None else float(margin)
        world, own = self._scan(check_q(q, batch=True), 2 * margin + 1e-4, stop_at=margin)
        return np.minimum(world, own) > margin


_THREAD = threading.local()
SHARED_SCENES = 2  # per thread: the checkers of the scenes used last


def shared_checker(scene: Scene, robot: Robot) -> HullChecker:
    """A :class:`HullChecker` of ``scene`` for ``robot`` at the default margin, shared with the other users
    of the same geometry in this thread (the last ``SHARED_SCENES`` scenes): it holds no state between
    calls, and building one makes a pybullet body per primitive (3.1 ms for an MπNet fixture scene, measured), which
    the problems of one scene need not pay each."""
    key = (robot.urdf_hash, robot.finger_width, *(np.ascontiguousarray(a, np.float64).tobytes() for a in (
        scene.cuboid_centers, scene.cuboid_dims, scene.cuboid_quats, scene.cylinder_centers, scene.cylinder_radii,
        scene.cylinder_heights, scene.cylinder_quats)))
    cache = _THREAD.__dict__.setdefault("checkers", {})
    if key not in cache:
        if len(cache) >= SHARED_SCENES:
            cache.pop(next(iter(cache)))
        cache[key] = HullChecker(scene, robot)
    cache[key] = cache.pop(key)  # most recent last
    return cache[key]


def _robot_bodies(robot: Robot) -> tuple:
    """``(pybullet, client, link bodies (L,), ball centres (L, 3), ball radii (L,))`` of ``robot`` in this
    thread's shared client: one body per collision link, its mesh's convex hull, and a ball around each
    hull (link frame) for the broad phase."""
    from datagen.runtime.quiet import pybullet

    cache = _THREAD.__dict__.setdefault("bodies", {})
    key = (robot.urdf_hash, robot.finger_width)
    if key not in cache or not cache[key][0].isConnected(cache[key][1]):
        pb = pybullet()
        c = pb.connect(pb.DIRECT)
        hulls = [np.asarray(robot.collision_meshes[int(i)].convex_hull.vertices) for i in robot.collision_links()]
        links = [_body(pb, c, pb.createCollisionShape(pb.GEOM_MESH, vertices=v.tolist(), physicsClientId=c))
                 for v in hulls]
        center = np.array([0.5 * (v.min(0) + v.max(0)) for v in hulls]).reshape(-1, 3)
        radius = np.array([np.linalg.norm(v - m, axis=1).max() for v, m in zip(hulls, center)])
        cache[key] = (pb, c, links, center, radius)
    return cache[key]


def _body(pb, client: int, shape: int, center=(0.0, 0.0, 0.0), quat_wxyz=(1.0, 0.0, 0.0, 0.0)) -> int:
    w, x, y, z = (float(v) for v in quat_wxyz)
    body = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, basePosition=[float(v) for v in center],
                              baseOrientation=[x, y, z, w], physicsClientId=client)
    # pybullet pads convex shapes with a margin by default: distances came out ~1 mm short of FCL's
    pb.changeDynamics(body, -1, collisionMargin=0.0, physicsClientId=client)
    return body


class SurfaceChecker:
    """The precise tier in a world known only through ``sdf`` (:class:`~datagen.world.sdf.WorldSDF`, e.g. an ESDF):
    points on every moving link's convex hull, at most ``spacing`` [m] apart, against the world's signed
    distance, at its own resolution; self pairs as :class:`HullChecker` in an empty scene.

    Distances and validity are the samples' (no hull point is farther than ``spacing / 2`` from one, so the
    true world distance is at most that much smaller): against a 1.5 cm-voxel ESDF of a partial view, a
    bound that does not shrink as a path is subdivided would refuse every motion near a surface.
    """

    robot: Robot
    name = "hull points against the SDF"

    def __init__(self, world, robot: Robot | None = None, margin: float = MARGIN, spacing: float = SPACING):
        self.world, self.robot = world, robot or default_robot()
        self.margin, self.spacing = float(margin), float(spacing)
        self._self = HullChecker(Scene.from_primitives("empty"), self.robot, margin)
        self._points = surface_points(self.robot, self.spacing)

    def _world(self, q: np.ndarray, limit: float) -> np.ndarray:
        """Smallest SDF value [m] over the surface points, capped at ``limit``: ``q (N, 7)`` -> ``(N,)``.
        Patches whose bounding ball is farther than ``limit`` are not looked into."""
        sp = self._points
        frames = self.robot.fk(q)  # (N, F, 4, 4)
        T = frames[:, sp.patch_frame]
        centers = (T[..., :3, :3] @ sp.patch_center[:, :, None])[..., 0] + T[..., :3, 3]
        d, _ = self.world.sdf(centers.reshape(-1, 3))
        n, p = np.nonzero(np.asarray(d, float).reshape(len(q), -1) - sp.patch_radius < limit)
        out = np.full(len(q), float(limit))
        if len(n):
            size = sp.patch_start[p + 1] - sp.patch_start[p]
            idx = np.repeat(sp.patch_start[p] - np.cumsum(size) + size, size) + np.arange(size.sum())
            rows = np.repeat(n, size)
            T = frames[rows, sp.frame[idx]]
            pts = (T[:, :3, :3] @ sp.local[idx, :, None])[..., 0] + T[:, :3, 3]
            d, _ = self.world.sdf(pts)
            np.minimum.at(out, rows, np.asarray(d, float))
        return out

    def distances(self, q: np.ndarray, limit: float = REACH) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`HullChecker.distances`: world ``(N,)`` (the samples', see the class) and self ``(N,)`` [m]."""
        q = check_q(q, batch=True)
        return self._world(q, limit), self._self.distances(q, limit)[1]

    def config_free(self, q: np.ndarray, margin: float | None = None) -> np.ndarray:
        """``q (N, 7)`` -> ``(N,)`` bool: every surface point farther than ``margin`` [m] from the world and
        the self pairs apart (joint limits not checked)."""
        q = check_q(q, batch=True)
        margin = self.margin if margin is None else float(margin)
        ok = self._world(q, margin + 1e-4) > margin
        ok[ok] = self._self.config_free(q[ok], margin)
        return ok


@dataclass(frozen=True)
class SurfacePoints:
    """Points on the convex hulls of the links a joint moves, grouped in patches for a broad phase.

    ``frame (S,)`` the link frame of each point, ``local (S, 3)`` [m] the point in it, sorted by patch;
    patch k holds points ``patch_start[k]:patch_start[k + 1]``, all on link ``patch_frame[k]`` within
    ``patch_radius[k]`` of ``patch_center[k]`` (link frame)."""

    frame: np.ndarray
    local: np.ndarray
    patch_frame: np.ndarray
    patch_center: np.ndarray
    patch_radius: np.ndarray
    patch_start: np.ndarray


PATCH = 0.05  # m: side of the link-frame cells that group surface points


@functools.lru_cache(maxsize=4)
def surface_points(robot: Robot, spacing: float) -> SurfacePoints:
    """The :class:`SurfacePoints` of ``robot``: no hull point is farther than ``spacing / 2`` [m] from one."""
    moving = [int(i) for i in robot.collision_links() if robot.moved_by[i].any()]
    points = [_grid_points(robot.collision_meshes[i].convex_hull, spacing) for i in moving]
    frame = np.concatenate([np.full(len(p), i) for i, p in zip(moving, points)])
    local = np.concatenate(points)
    cell = np.floor(local / PATCH).astype(np.int64)
    _, patch = np.unique(np.column_stack([frame, cell]), axis=0, return_inverse=True)
    patch = patch.reshape(-1)
    order = np.argsort(patch, kind="stable")
    frame, local, patch = frame[order], local[order], patch[order]
    start = np.searchsorted(patch, np.arange(patch.max() + 2))
    center = np.array([0.5 * (local[a:b].min(0) + local[a:b].max(0)) for a, b in zip(start[:-1], start[1:])])
    radius = np.array([np.linalg.norm(local[a:b] - c, axis=1).max() for a, b, c in zip(start[:-1], start[1:], center)])
    return SurfacePoints(frame, local, frame[start[:-1]], center, radius, start)


def _grid_points(hull, spacing: float) -> np.ndarray:
    """A barycentric grid on every face with sub-triangle edges of at most ``e = spacing · √3 / 2`` (a triangle
    whose edges are at most ``e`` lies within ``e / √3`` of its corners) -> ``(S, 3)``, duplicates merged."""
    e = 0.5 * np.sqrt(3.0) * spacing
    tri = np.asarray(hull.vertices, float)[np.asarray(hull.faces)]  # (F, 3, 3)
    steps = np.maximum(1, np.ceil(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1).max(axis=1) / e)).astype(int)
    out = []
    for n in np.unique(steps):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        w = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], -1) / n  # (W, 3) barycentric weights
        out.append(np.einsum("wk,fkd->fwd", w, tri[steps == n]).reshape(-1, 3))
    return np.unique(np.round(np.concatenate(out), 7), axis=0)
