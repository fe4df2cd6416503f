"""The precise tier of the planning model: each link's convex hull against the scene's exact primitives
and the checked self pairs, in pybullet.

The spheres of :mod:`datagen.collision` bulge 1–2.5 cm out of the links, so near contact they call free
configurations colliding. This checker decides validity there (the planning checker asks it only about
configurations the spheres flag). It uses pybullet's GJK/EPA on convex hull shapes, an engine apart
from the ground truth's FCL, so the benchmark never scores a planner with its own checker.
"""

from __future__ import annotations

import numpy as np

from datagen.robot import Robot, check_q, default_robot
from datagen.scene import Scene
from datagen.transforms import matrix_to_quat

MARGIN = 5e-4  # m: a configuration closer than this to contact counts as colliding
TOLERANCE = 1e-4  # m: GJK/EPA distances here and FCL's differ by up to 0.04 mm (tests/test_hullcheck.py)
REACH = 0.02  # m: distances are capped here by default (farther pairs are not looked at)


class HullChecker:
    """``config_free(q (N, 7)) -> (N,)`` bool and ``distances(q) -> (world (N,), self (N,))`` [m] for one scene.

    Owns a pybullet DIRECT client with one body per collision link (its mesh's convex hull) and one
    per primitive; links no joint moves are not tested against the world (the base rests on a mount);
    link pairs are those of the ground truth's self-collision list.
    """

    robot: Robot

    def __init__(self, scene: Scene, robot: Robot | None = None, margin: float = MARGIN):
        import pybullet as pb

        from datagen.groundtruth import self_collision_pairs

        if not isinstance(scene, Scene):
            raise TypeError(f"expected a datagen.scene.Scene, got {type(scene).__name__}")
        self.robot = robot or default_robot()
        self.margin = float(margin)
        self._pb = pb
        self._client = c = pb.connect(pb.DIRECT)
        self.links = np.array(self.robot.collision_links())
        links = [self._body(pb.createCollisionShape(
            pb.GEOM_MESH, vertices=np.asarray(self.robot.collision_meshes[int(i)].convex_hull.vertices).tolist(),
            physicsClientId=c)) for i in self.links]
        obstacles = [self._body(pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(0.5 * np.asarray(b.dims)).tolist(),
                                                        physicsClientId=c), b.center, b.quat)
                     for b in scene.cuboids()]
        obstacles += [self._body(pb.createCollisionShape(pb.GEOM_CYLINDER, radius=float(b.radius),
                                                         height=float(b.height), physicsClientId=c), b.center, b.quat)
                      for b in scene.cylinders()]
        world = np.flatnonzero(self.robot.moved_by[self.links].any(axis=1))
        pairs = [(int(s), len(links) + k) for s in world for k in range(len(obstacles))]
        pairs += [(int(a), int(b)) for a, b in self_collision_pairs(self.robot)]
        self._pairs = np.array(pairs, dtype=int).reshape(-1, 2)  # rows into bodies; b >= L: an obstacle
        self._is_self = self._pairs[:, 1] < len(links)
        self._bodies = links + obstacles
        box = [pb.getAABB(o, physicsClientId=c) for o in obstacles]
        self._obstacle_box = np.array(box, float).reshape(-1, 2, 3)
        self._links = links

    def _body(self, shape: int, center=(0.0, 0.0, 0.0), quat_wxyz=(1.0, 0.0, 0.0, 0.0)) -> int:
        w, x, y, z = (float(v) for v in quat_wxyz)
        body = self._pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                        basePosition=[float(v) for v in center], baseOrientation=[x, y, z, w],
                                        physicsClientId=self._client)
        # pybullet pads convex shapes with a margin by default: distances came out ~1 mm short of FCL's
        self._pb.changeDynamics(body, -1, collisionMargin=0.0, physicsClientId=self._client)
        return body

    def close(self) -> None:
        if self._client is not None and self._pb.isConnected(self._client):
            self._pb.disconnect(self._client)
        self._client = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may be gone already
            pass

    def distances(self, q: np.ndarray, limit: float = REACH) -> tuple[np.ndarray, np.ndarray]:
        """Smallest distance [m] of the world pairs and of the self pairs (negative: penetration), each
        capped at ``limit``: ``q (N, 7)`` -> ``(N,)``, ``(N,)``.

        Pairs whose bounding boxes are farther apart than ``limit`` are skipped; the rest get pybullet's
        exact closest points (``getClosestPoints``; contact points of ``performCollisionDetection`` miss
        pairs a few mm apart)."""
        q = check_q(q, batch=True)
        pb, c = self._pb, self._client
        out = np.full((2, len(q)), float(limit))
        frames = self.robot.fk(q)[:, self.links]
        quats = matrix_to_quat(frames[..., :3, :3])[..., [1, 2, 3, 0]]
        a, b = self._pairs.T
        for n, (T, xyzw) in enumerate(zip(frames, quats)):
            for body, pos, quat in zip(self._links, T[:, :3, 3].tolist(), xyzw.tolist()):
                pb.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=c)
            boxes = np.concatenate([np.array([pb.getAABB(k, physicsClientId=c) for k in self._links]),
                                    self._obstacle_box])
            gap = np.maximum(boxes[a, 0] - boxes[b, 1], boxes[b, 0] - boxes[a, 1]).max(axis=1)
            for i in np.flatnonzero(gap < limit):
                pts = pb.getClosestPoints(self._bodies[a[i]], self._bodies[b[i]], distance=float(limit),
                                          physicsClientId=c)
                d = min((p[8] for p in pts), default=limit)
                k = int(self._is_self[i])
                out[k, n] = min(out[k, n], d)
        return out[0], out[1]

    def config_free(self, q: np.ndarray, margin: float | None = None) -> np.ndarray:
        """``q (N, 7)`` -> ``(N,)`` bool: every checked pair farther apart than ``margin`` [m] (default
        ``self.margin``). Joint limits are not checked."""
        margin = self.margin if margin is None else float(margin)
        return np.minimum(*self.distances(q, limit=2 * margin + 1e-4)) > margin
