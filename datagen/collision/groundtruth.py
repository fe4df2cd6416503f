"""Ground-truth collision checking: the robot's collision meshes against the exact primitives, with FCL.

This is the independent judge of the dataset and the benchmark (the planning checker's spheres are
only an approximation of it). Every Panda collision mesh is convex (hull volume equals mesh volume,
except link6 whose open mesh is replaced by its hull — pybullet does the same), so links are
``fcl.Convex`` solids: an obstacle fully inside a link still collides, and FCL's signed distance
gives the penetration depth. Obstacles are ``fcl.Box`` / ``fcl.Cylinder``, never tessellations.

Speed comes from a vectorised broad phase: oriented bounding boxes of every link at every
configuration are tested against the obstacles' boxes (and against each other for self-collision)
with a compiled separating-axis test, and only overlapping pairs reach FCL; a far-away robot costs
no FCL call at all. Along a trajectory, a segment is subdivided only where a link's box grown by
its motion bound touches something. Wrist pairs whose boxes always overlap are settled by
clearance tables (:class:`ClearanceTable`).
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass, replace

import numpy as np

from datagen.robot.derivatives import REST_PAD, at_rest, finite_differences
from datagen.robot.model import Robot, check_q, default_robot
from datagen.robot.transforms import quat_to_matrix
from datagen.world.scene import Scene

SELF_COLLISION_FILE = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "self_collision.json")
REASONS = ("", "collision", "self_collision", "joint_limits", "velocity", "acceleration", "jerk", "too_long")
# Configurations one dense check may test (5x the 3204 that bound the worst of 5185 expert trajectories): a
# trajectory needing more fails as ``too_long`` where the budget runs out, so a hostile one (every
# waypoint a full-range swing) costs bounded time and memory.
MAX_DENSE = 16384
OBB_MARGIN = 1e-4  # m added to every link box so float rounding never lets the broad phase miss a contact
POSITION_TOL = 1e-5  # rad: joint limits are met within float32 rounding of stored trajectories
DERIVATIVE_TOL = 1e-3  # relative: finite differences of float32 waypoints at dt ~ 0.02 s err by ~1e-4


@dataclass(frozen=True)
class TrajectoryCheck:
    """Verdict on one trajectory.

    ``reason`` is one of REASONS ('' when ``ok``); ``waypoint`` the first failing waypoint index,
    fractional between waypoints for collisions (-1.0 when ok); ``bodies`` the pairs of body names
    in contact there (links by URDF name, obstacles as ``"cuboid k"`` / ``"cylinder k"``);
    ``penetration`` the deepest penetration among them [m] (0.0 when none).
    """

    ok: bool
    reason: str = ""
    waypoint: float = -1.0
    bodies: tuple[tuple[str, str], ...] = ()
    penetration: float = 0.0


class RobotGeometry:
    """FCL solids, bounding boxes and lever arms of a robot's collision links (built once per robot).

    ``links (L,)`` frame indices carrying a mesh; ``obb_center (L,3)``, ``obb_axes (L,3,3)`` (columns)
    and ``obb_half (L,3)`` bound each convex hull in its link frame; ``lever (7, L)`` bounds the
    distance of link l's points from joint j's origin, so a joint step ``dq`` moves no point of
    link l more than ``(|dq| @ lever)[l]``.
    """

    def __init__(self, robot: Robot):
        import fcl

        self.robot = robot
        self.links = np.array(robot.collision_links())
        self.names = [robot.names[i] for i in self.links]
        hulls = [robot.collision_meshes[int(i)].convex_hull for i in self.links]
        self.shapes = []
        centers, axes, halves = [], [], []
        for hull in hulls:
            faces = np.hstack([np.full((len(hull.faces), 1), 3), hull.faces]).ravel()
            self.shapes.append(fcl.Convex(np.asarray(hull.vertices, float), len(hull.faces), faces))
            obb = hull.bounding_box_oriented
            centers.append(obb.primitive.transform[:3, 3])
            axes.append(obb.primitive.transform[:3, :3])
            halves.append(0.5 * np.asarray(obb.primitive.extents) + OBB_MARGIN)
        self.obb_center = np.array(centers)
        self.obb_axes = np.array(axes)
        self.obb_half = np.array(halves)
        self.lever = _lever_arms(robot, self.links, [np.asarray(h.vertices) for h in hulls])
        # Links no joint moves (panda_link0) are bolted to the mount: the scene may touch them (MπNet's
        # tabletop plate does) and no plan can change that, so they are not tested against the world.
        self.world_slots = np.flatnonzero(robot.moved_by[self.links].any(axis=1))

    def link_boxes(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World OBBs of the links: ``frames (N, F, 4, 4)`` -> centers ``(N, L, 3)``, axes ``(N, L, 3, 3)``."""
        T = frames[:, self.links]
        R = T[..., :3, :3]
        centers = (R @ self.obb_center[:, :, None])[..., 0] + T[..., :3, 3]
        return centers, R @ self.obb_axes

    def objects(self) -> list:
        """Fresh FCL collision objects of the links (``(L,)``, one per slot). Each checker owns its
        own, so checkers in different threads never move each other's links."""
        import fcl

        return [fcl.CollisionObject(shape, fcl.Transform()) for shape in self.shapes]


def place(obj, frame: np.ndarray):
    """Move an FCL object to the base-frame pose ``frame (4, 4)``; returns the object."""
    import fcl

    obj.setTransform(fcl.Transform(frame[:3, :3], frame[:3, 3]))
    return obj


def robot_geometry(robot: Robot | None = None) -> RobotGeometry:
    """The cached :class:`RobotGeometry` of ``robot`` (default: the shared Panda)."""
    return _geometry(robot or default_robot())


@functools.lru_cache(maxsize=4)
def _geometry(robot: Robot) -> RobotGeometry:
    return RobotGeometry(robot)


def self_collision_pairs(robot: Robot | None = None) -> np.ndarray:
    """Link pairs checked for self-collision, as ``(P, 2)`` slots into :class:`RobotGeometry` links.

    Read from the package data made by ``scripts/self_collision_pairs.py``.
    """
    return _pairs(robot or default_robot())


def _read_pair_file() -> dict:
    if not os.path.exists(SELF_COLLISION_FILE):
        raise FileNotFoundError(f"self-collision pair list not found: {SELF_COLLISION_FILE} "
                                "(make it with scripts/self_collision_pairs.py)")
    with open(SELF_COLLISION_FILE) as fh:
        return json.load(fh)


@functools.lru_cache(maxsize=4)
def _pairs(robot: Robot) -> np.ndarray:
    geom = robot_geometry(robot)
    pairs = _read_pair_file()["pairs"]
    unknown = sorted({n for p in pairs for n in p} - set(geom.names))
    if unknown:
        raise ValueError(f"{SELF_COLLISION_FILE}: links {unknown} are not collision links of the robot")
    slot = {n: k for k, n in enumerate(geom.names)}
    return np.array([[slot[a], slot[b]] for a, b in pairs], dtype=int).reshape(-1, 2)


@dataclass(frozen=True)
class ClearanceTable:
    """Lower bound of one self pair's clearance as a function of one joint.

    For pairs two joints apart (``scripts/self_collision_pairs.py``): ``clearance (G,)`` [m] bounds
    the pair's signed distance from below at joint ``joint`` = ``start + i * step``, whatever the
    other joint; ``lever`` bounds the pair's relative point motion per radian of ``joint``.
    """

    pair: int  # row in the self-collision pair list
    joint: int
    start: float
    step: float
    clearance: np.ndarray
    lever: float

    def free(self, qj: np.ndarray, slack: np.ndarray | float = 0.0) -> np.ndarray:
        """``qj (M,)`` joint values, each allowed to move by ``slack (M,)`` rad -> ``(M,)`` bool: the
        pair is certainly apart."""
        i = np.clip(np.rint((qj - self.start) / self.step).astype(int), 0, len(self.clearance) - 1)
        return self.clearance[i] - self.lever * (np.abs(qj - (self.start + i * self.step)) + slack) > 0


def clearance_tables(robot: Robot | None = None) -> tuple[ClearanceTable, ...]:
    """The :class:`ClearanceTable` s of the self-collision package data: none for a robot other
    than the one they were computed for (another URDF or finger width)."""
    return _tables(robot or default_robot())


@functools.lru_cache(maxsize=4)
def _tables(robot: Robot) -> tuple[ClearanceTable, ...]:
    geom = robot_geometry(robot)
    pairs = self_collision_pairs(robot)
    doc = _read_pair_file()
    made_for = doc.get("method", {})
    if made_for.get("urdf_sha256") != robot.urdf_hash or made_for.get("finger_width") != robot.finger_width:
        return ()
    doc = doc.get("clearance_tables", {})
    slot = {n: k for k, n in enumerate(geom.names)}
    row = {(int(a), int(b)): i for i, (a, b) in enumerate(pairs)}
    out = []
    for key, t in doc.items():
        a, b = (slot[n] for n in key.split("/"))
        out.append(ClearanceTable(row[a, b], int(t["joint"]), float(t["start"]), float(t["step"]),
                                  np.asarray(t["clearance"], float) * float(t["unit"]),
                                  float(geom.lever[int(t["joint"]), b])))
    return tuple(out)


def obb_overlap(ca, Ra, ha, cb, Rb, hb) -> np.ndarray:
    """Separating-axis test of oriented boxes, vectorised over M pairs.

    ``ca, cb (M, 3)`` centres, ``Ra, Rb (M, 3, 3)`` axes as columns, ``ha, hb (M, 3)`` half extents
    -> ``(M,)`` bool, True where the boxes overlap (touching counts as overlap).
    """
    args = [np.ascontiguousarray(x, dtype=np.float64) for x in (ca, Ra, ha, cb, Rb, hb)]
    out = np.empty(len(args[0]), np.bool_)
    _obb_kernel()(*args, out)
    return out


@functools.cache
def _obb_kernel():
    """The compiled SAT loop (numba, cached on disk; numpy's batched 3x3 products cost ~0.6 µs a pair)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def kernel(ca, Ra, ha, cb, Rb, hb, out):
        R = np.empty((3, 3))
        A = np.empty((3, 3))
        t = np.empty(3)
        for m in range(ca.shape[0]):
            for i in range(3):
                t[i] = 0.0
                for k in range(3):
                    t[i] += Ra[m, k, i] * (cb[m, k] - ca[m, k])
                for j in range(3):
                    r = 0.0
                    for k in range(3):
                        r += Ra[m, k, i] * Rb[m, k, j]
                    R[i, j] = r
                    A[i, j] = abs(r) + 1e-9  # guards the edge-edge axes of (nearly) parallel edges
            sep = False
            for i in range(3):  # faces of a
                if abs(t[i]) > ha[m, i] + hb[m, 0] * A[i, 0] + hb[m, 1] * A[i, 1] + hb[m, 2] * A[i, 2]:
                    sep = True
            for j in range(3):  # faces of b
                tb = t[0] * R[0, j] + t[1] * R[1, j] + t[2] * R[2, j]
                if abs(tb) > ha[m, 0] * A[0, j] + ha[m, 1] * A[1, j] + ha[m, 2] * A[2, j] + hb[m, j]:
                    sep = True
            if not sep:
                for i in range(3):  # edge-edge axes a_i x b_j
                    i1, i2 = (i + 1) % 3, (i + 2) % 3
                    for j in range(3):
                        j1, j2 = (j + 1) % 3, (j + 2) % 3
                        ra = ha[m, i1] * A[i2, j] + ha[m, i2] * A[i1, j]
                        rb = hb[m, j1] * A[i, j2] + hb[m, j2] * A[i, j1]
                        if abs(t[i2] * R[i1, j] - t[i1] * R[i2, j]) > ra + rb:
                            sep = True
            out[m] = not sep

    return kernel


def link_pairs_in_collision(q: np.ndarray, pairs: np.ndarray, robot: Robot | None = None) -> np.ndarray:
    """Mesh self-collision of given link pairs: ``q (N, 7)``, ``pairs (P, 2)`` slots -> ``(N, P)`` bool."""
    import fcl

    q = check_q(q, batch=True)
    geom = robot_geometry(robot)
    frames = geom.robot.fk(q)
    out = np.zeros((len(q), len(pairs)), bool)
    objs = geom.objects()
    lc, la = geom.link_boxes(frames)
    n, p = _self_candidates(lc, la, np.broadcast_to(geom.obb_half, lc.shape), pairs)
    req = fcl.CollisionRequest()
    for ni, pi in zip(n, p):
        a, b = pairs[pi]
        oa = place(objs[a], frames[ni, geom.links[a]])
        ob = place(objs[b], frames[ni, geom.links[b]])
        out[ni, pi] = fcl.collide(oa, ob, req, fcl.CollisionResult()) > 0
    return out


class GroundTruthChecker:
    """Exact collision and limit checks of a robot in one scene.

    ``scene`` a :class:`Scene`; ``robot`` defaults to the shared Panda. Self-collision covers the
    link pairs of ``datagen/data/self_collision.json``.
    """

    def __init__(self, scene: Scene, robot: Robot | None = None):
        import fcl

        if not isinstance(scene, Scene):
            raise TypeError(f"expected a datagen.world.scene.Scene, got {type(scene).__name__}")
        self.robot = robot or default_robot()
        self.geometry = robot_geometry(robot)
        self.link_objects = self.geometry.objects()
        self.pairs = self_collision_pairs(robot)
        self.tables = clearance_tables(robot)
        s = scene
        for name in ("cuboid_centers", "cuboid_dims", "cuboid_quats", "cylinder_centers", "cylinder_radii",
                     "cylinder_heights", "cylinder_quats"):
            arr = np.asarray(getattr(s, name), float)
            if not np.all(np.isfinite(arr)) or (name.endswith(("dims", "radii", "heights")) and np.any(arr < 0)):
                raise ValueError(f"scene {name} must be finite" +
                                 (" and non-negative" if name.endswith(("dims", "radii", "heights")) else ""))
        R_cub = quat_to_matrix(s.cuboid_quats).reshape(-1, 3, 3)
        R_cyl = quat_to_matrix(s.cylinder_quats).reshape(-1, 3, 3)
        self.obstacle_names = [f"cuboid {k}" for k in range(s.n_cuboids)] + \
                              [f"cylinder {k}" for k in range(s.n_cylinders)]
        shapes = [fcl.Box(*d) for d in s.cuboid_dims] + \
                 [fcl.Cylinder(r, h) for r, h in zip(s.cylinder_radii, s.cylinder_heights)]
        centers = np.concatenate([s.cuboid_centers, s.cylinder_centers]).reshape(-1, 3)
        rots = np.concatenate([R_cub, R_cyl]).reshape(-1, 3, 3)
        self.obstacles = [fcl.CollisionObject(g, fcl.Transform(R, c)) for g, R, c in zip(shapes, rots, centers)]
        # obstacle OBBs for the broad phase; a cylinder's box is (r, r, h/2)
        self.box_center = centers
        self.box_axes = rots
        self.box_half = np.concatenate([0.5 * s.cuboid_dims,
                                        np.stack([s.cylinder_radii, s.cylinder_radii, 0.5 * s.cylinder_heights],
                                                 -1).reshape(-1, 3)]).reshape(-1, 3)

    # ------------------------------------------------------------------ configurations
    def config_free(self, q: np.ndarray) -> np.ndarray:
        """``q (N, 7)`` -> ``(N,)`` bool: no link touches an obstacle or a checked link. Limits not checked."""
        q = check_q(q, batch=True)
        return self._first_contacts(q) < 0

    def contacts(self, q: np.ndarray) -> tuple[tuple[tuple[str, str], ...], float]:
        """Bodies in contact at one configuration ``q (7,)`` and the deepest penetration [m]."""
        return self._contacts_at(self.robot.fk(_one_config(q)))

    def signed_distance(self, q: np.ndarray) -> float:
        """Smallest signed distance [m] between checked bodies at one configuration ``q (7,)``
        (negative: penetration depth), over every link–obstacle and self pair (no broad phase)."""
        import fcl

        frame = self.robot.fk(_one_config(q))
        geom = self.geometry
        objs = [place(o, frame[link]) for o, link in zip(self.link_objects, geom.links)]
        req = fcl.DistanceRequest(enable_signed_distance=True)
        pairs = [(objs[s], b) for s in geom.world_slots for b in self.obstacles]
        pairs += [(objs[a], objs[b]) for a, b in self.pairs]
        return float(min(fcl.distance(a, b, req, fcl.DistanceResult()) for a, b in pairs))

    # ------------------------------------------------------------------ trajectories
    def accepts(self, trajectory) -> tuple[bool, str]:
        """The expert's acceptance test of a :class:`~datagen.world.types.Trajectory` at its own dt,
        executed from rest to rest as the benchmark scores it: ``(passes, reason)``, as
        :func:`datagen.planning.expert.solve` takes it."""
        check = self.check_trajectory(trajectory.q, trajectory.dt, rest_to_rest=True)
        return check.ok, check.reason

    def check_trajectory(self, q: np.ndarray, dt: float | None = None, max_step: float = 0.005,
                         rest_to_rest: bool = False) -> TrajectoryCheck:
        """Check waypoints ``q (T, 7)``: joint limits, velocity/acceleration/jerk (when ``dt`` [s] is
        given) and collisions, densely between waypoints so no robot point moves more than
        ``max_step`` [m] between two checks. Reports the earliest failure along the trajectory.
        The cost is bounded: the dense check ends where the path first leaves the joint limits and
        after :data:`MAX_DENSE` configurations (then ``too_long``). ``rest_to_rest``: the
        derivatives include leaving rest at the start and coming to rest at the end
        (:func:`datagen.robot.derivatives.at_rest`), as a robot executes the trajectory."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != 7 or len(q) < 2:
            raise ValueError(f"expected a trajectory of shape (T>=2, 7), got {q.shape}")
        check_q(q)
        if not max_step > 0:
            raise ValueError(f"max_step must be positive, got {max_step}")
        failure = self._limit_failure(q, dt, REST_PAD if rest_to_rest else 0)
        end = len(q) - 1 if failure is None else int(failure.waypoint)
        path, s = q[: end + 1], 1.0
        if failure is not None and failure.reason == "joint_limits" and end > 0:
            # checked only up to where the last segment leaves the limits: a waypoint 1000 rad out
            # costs no more than the boundary it crosses
            lim = self.robot.limits
            s = _exit_fraction(q[end - 1], q[end], lim.lower - POSITION_TOL, lim.upper + POSITION_TOL)
            path = np.concatenate([q[:end], q[end - 1] + s * (q[end] - q[end - 1])[None]])
        hit = self._dense_collision(path, max_step)
        if hit is not None and s < 1.0 and hit.waypoint > end - 1:  # a fraction of the whole segment
            hit = replace(hit, waypoint=end - 1 + (hit.waypoint - (end - 1)) * s)
        if hit is not None and (failure is None or hit.waypoint <= failure.waypoint):
            return hit
        return failure or TrajectoryCheck(ok=True)

    def _limit_failure(self, q: np.ndarray, dt: float | None, pad: int = 0) -> TrajectoryCheck | None:
        lim = self.robot.limits
        first = {}
        bad = ~lim.within(q, tol=POSITION_TOL)
        if bad.any():
            first["joint_limits"] = float(np.argmax(bad))
        if dt is not None:
            if len(q) < 4:
                raise ValueError(f"a limit check with dt needs T >= 4 waypoints, got {len(q)}")
            derivs = finite_differences(at_rest(q, pad), dt)
            for k, (name, d, cap) in enumerate(zip(("velocity", "acceleration", "jerk"), derivs,
                                                   (lim.velocity, lim.acceleration, lim.jerk))):
                bad = np.any(np.abs(d) > cap * (1 + DERIVATIVE_TOL), axis=1)
                if bad.any():
                    # backward differences end at waypoint i+k+1 (of the padded q: a rest state counts as its end)
                    first[name] = float(np.clip(np.argmax(bad) + k + 1 - pad, 0, len(q) - 1))
        if not first:
            return None
        reason = min(first, key=lambda r: (first[r], REASONS.index(r)))
        return TrajectoryCheck(ok=False, reason=reason, waypoint=first[reason])

    def _dense_collision(self, q: np.ndarray, max_step: float) -> TrajectoryCheck | None:
        """Earliest contact along the joint-space segments of ``q (T, 7)``, or None.

        A link's swept volume over a segment lies inside its box at the segment start grown by the
        segment's motion bound, so only (segment, link, obstacle) triples whose grown boxes overlap
        are sampled densely, at the step the links involved need. Segments are checked in order
        while their configurations (at least one each) fit :data:`MAX_DENSE`; if some do not and no
        contact came first, the result is ``too_long`` at the first segment left unchecked.
        """
        geom = self.geometry
        if len(q) == 1:  # a failure at waypoint 0 still needs that waypoint checked
            q = np.repeat(q, 2, axis=0)
        n_segments = len(q) - 1
        q = q[: MAX_DENSE + 1]  # more segments than the budget cannot fit it
        lc, la = geom.link_boxes(self.robot.fk(q[:-1]))
        motion = np.abs(np.diff(q, axis=0)) @ geom.lever  # (T-1, L) bound on each link's point motion
        grown = geom.obb_half + motion[..., None]
        wk, wl, wb = self._world_candidates(lc, la, grown)
        sk, sp = self._untabulated(*_self_candidates(lc, la, grown, self.pairs), q[:-1], np.abs(np.diff(q, axis=0)))
        need = np.zeros(len(q) - 1)
        np.maximum.at(need, wk, motion[wk, wl])
        np.maximum.at(need, sk, np.maximum(motion[sk, self.pairs[sp, 0]], motion[sk, self.pairs[sp, 1]]))
        n_sub = np.maximum(1, np.ceil(need / max_step).astype(int))
        counts = np.zeros(len(q) - 1, int)
        involved = np.union1d(wk, sk)
        counts[involved] = n_sub[involved] + 1  # both segment ends included
        fit = int(np.searchsorted(np.cumsum(np.maximum(counts, 1)), MAX_DENSE, side="right"))  # segments
        counts[fit:] = 0
        beyond = None if fit == n_segments else TrajectoryCheck(ok=False, reason="too_long", waypoint=float(fit))
        if counts.sum() == 0:
            return beyond
        seg = np.repeat(np.arange(len(q) - 1), counts)
        frac = _ranges(counts) / n_sub[seg]
        dense = q[seg] + frac[:, None] * (q[seg + 1] - q[seg])
        offsets = np.cumsum(counts) - counts
        # every segment-level candidate is retested (exact boxes, then FCL) at its segment's samples
        wn = np.repeat(offsets[wk], counts[wk]) + _ranges(counts[wk])
        sn = np.repeat(offsets[sk], counts[sk]) + _ranges(counts[sk])
        wl, wb, sp = np.repeat(wl, counts[wk]), np.repeat(wb, counts[wk]), np.repeat(sp, counts[sk])
        frames = self.robot.fk(dense)
        dc, da = geom.link_boxes(frames)
        keep = obb_overlap(dc[wn, wl], da[wn, wl], geom.obb_half[wl], self.box_center[wb], self.box_axes[wb],
                           self.box_half[wb])
        a, b = self.pairs[sp, 0], self.pairs[sp, 1]
        keep_s = obb_overlap(dc[sn, a], da[sn, a], geom.obb_half[a], dc[sn, b], da[sn, b], geom.obb_half[b])
        own = self._untabulated(sn[keep_s], sp[keep_s], dense)
        first = self._narrow(frames, (wn[keep], wl[keep], wb[keep]), own, stop_at_first=True)
        hit = np.flatnonzero(first >= 0)
        if len(hit) == 0:
            return beyond
        k = hit[0]
        bodies, depth = self._contacts_at(frames[k])
        world = any(b in self.obstacle_names for _, b in bodies)
        return TrajectoryCheck(ok=False, reason="collision" if world else "self_collision",
                               waypoint=float(seg[k] + frac[k]), bodies=bodies, penetration=depth)

    # ------------------------------------------------------------------ narrow phase
    def _first_contacts(self, q: np.ndarray) -> np.ndarray:
        """``q (N, 7)`` -> ``(N,)`` int: -1 if free, else 0 (world contact) or 1 (self contact)."""
        frames = self.robot.fk(q)
        lc, la = self.geometry.link_boxes(frames)
        half = np.broadcast_to(self.geometry.obb_half, lc.shape)
        world = self._world_candidates(lc, la, half)
        own = self._untabulated(*_self_candidates(lc, la, half, self.pairs), q)
        return self._narrow(frames, world, own, stop_at_first=False)

    def _untabulated(self, n: np.ndarray, p: np.ndarray, q: np.ndarray, slack: np.ndarray | None = None):
        """Drop self candidates ``(config n, pair p)`` that a clearance table proves apart at ``q (N, 7)``
        (each joint free to move by ``slack (N, 7)``)."""
        drop = np.zeros(len(n), bool)
        for t in self.tables:
            m = np.flatnonzero(p == t.pair)
            drop[m] = t.free(q[n[m], t.joint], 0.0 if slack is None else slack[n[m], t.joint])
        return n[~drop], p[~drop]

    def _narrow(self, frames: np.ndarray, world: tuple, own: tuple, stop_at_first: bool) -> np.ndarray:
        """FCL on broad-phase survivors. ``world = (config, link slot, obstacle)`` and ``own = (config,
        pair)`` index arrays -> ``(N,)`` int as :meth:`_first_contacts`. With ``stop_at_first`` only
        the first colliding configuration (in index order) is marked."""
        import fcl

        wn, wl, wb = world
        sn, sp = own
        n = np.concatenate([wn, sn])
        kind = np.concatenate([np.zeros(len(wn), int), np.ones(len(sn), int)])
        a = np.concatenate([wl, self.pairs[sp, 0]])
        b = np.concatenate([wb, self.pairs[sp, 1]])
        out = np.full(len(frames), -1)
        req = fcl.CollisionRequest()
        placed = {}
        for i in np.lexsort((b, a, kind, n)):
            ni = n[i]
            if out[ni] >= 0:
                continue
            oa = self._placed(placed, ni, a[i], frames)
            ob = self.obstacles[b[i]] if kind[i] == 0 else self._placed(placed, ni, b[i], frames)
            if fcl.collide(oa, ob, req, fcl.CollisionResult()):
                out[ni] = kind[i]
                if stop_at_first:  # tests are sorted by configuration: all earlier ones were free
                    break
        return out

    def _placed(self, placed: dict, n: int, slot: int, frames: np.ndarray):
        # each link object is moved once per configuration; the cache remembers the last one
        if placed.get(slot) != n:
            place(self.link_objects[slot], frames[n, self.geometry.links[slot]])
            placed[slot] = n
        return self.link_objects[slot]

    def _world_candidates(self, lc: np.ndarray, la: np.ndarray, half: np.ndarray) -> tuple:
        """Broad phase: link boxes ``lc (N,L,3)``, ``la (N,L,3,3)``, ``half (N,L,3)`` against the
        obstacle boxes -> ``(config, link slot, obstacle)`` index arrays of overlapping pairs."""
        if len(self.obstacles) == 0:
            empty = np.zeros(0, int)
            return empty, empty, empty
        # bounding-sphere prefilter before the 15-axis test
        reach = np.linalg.norm(half, axis=-1)[:, :, None] + np.linalg.norm(self.box_half, axis=1)
        d = np.linalg.norm(lc[:, :, None, :] - self.box_center, axis=-1)
        n, l, k = np.nonzero(d <= reach)
        moving = np.isin(l, self.geometry.world_slots)
        n, l, k = n[moving], l[moving], k[moving]
        keep = obb_overlap(lc[n, l], la[n, l], half[n, l], self.box_center[k], self.box_axes[k], self.box_half[k])
        return n[keep], l[keep], k[keep]

    def _contacts_at(self, frame: np.ndarray) -> tuple[tuple[tuple[str, str], ...], float]:
        """All contacts at one configuration given its FK ``frame (F, 4, 4)``: names and max depth."""
        import fcl

        geom = self.geometry
        req, dreq = fcl.CollisionRequest(), fcl.DistanceRequest(enable_signed_distance=True)
        bodies, depth = [], 0.0
        objs = [place(o, frame[link]) for o, link in zip(self.link_objects, geom.links)]
        tests = [(objs[s], self.obstacles[k], geom.names[s], self.obstacle_names[k])
                 for s in geom.world_slots for k in range(len(self.obstacles))]
        tests += [(objs[a], objs[b], geom.names[a], geom.names[b]) for a, b in self.pairs]
        for oa, ob, na, nb in tests:
            if fcl.collide(oa, ob, req, fcl.CollisionResult()):
                bodies.append((na, nb))
                depth = max(depth, -fcl.distance(oa, ob, dreq, fcl.DistanceResult()))
        return tuple(bodies), float(depth)


def _self_candidates(lc: np.ndarray, la: np.ndarray, half: np.ndarray, pairs: np.ndarray) -> tuple:
    """Broad phase self tests: link boxes as in ``_world_candidates``, ``pairs (P, 2)`` slots ->
    ``(config, pair)`` index arrays whose boxes overlap."""
    a, b = pairs[:, 0], pairs[:, 1]
    reach = np.linalg.norm(half[:, a], axis=-1) + np.linalg.norm(half[:, b], axis=-1)
    n, p = np.nonzero(np.linalg.norm(lc[:, a] - lc[:, b], axis=-1) <= reach)
    a, b = a[p], b[p]
    keep = obb_overlap(lc[n, a], la[n, a], half[n, a], lc[n, b], la[n, b], half[n, b])
    return n[keep], p[keep]


def _exit_fraction(a: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Fraction in [0, 1] of the joint-space segment ``a (7,)`` -> ``b (7,)`` [rad] at which it first
    leaves the box ``[lower, upper] (7,)`` (``a`` inside; 1.0 if it never does)."""
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(d > 0, (upper - a) / d, np.where(d < 0, (lower - a) / d, np.inf))
    return float(np.clip(s.min(), 0.0, 1.0))


def _one_config(q: np.ndarray) -> np.ndarray:
    q = check_q(q)
    if q.shape != (7,):
        raise ValueError(f"expected one configuration of shape (7,), got {q.shape}")
    return q


def _ranges(counts: np.ndarray) -> np.ndarray:
    """``concatenate([arange(c) for c in counts])`` without the loop."""
    counts = np.asarray(counts, int)
    return np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)


def _lever_arms(robot: Robot, links: np.ndarray, vertices: list[np.ndarray]) -> np.ndarray:
    """``(7, L)`` upper bound of the distance from joint j's origin to any point of link l (0 where
    joint j does not move link l).

    The distance from a frame's origin to its parent's is fixed by the URDF, so the chain of those
    distances plus the farthest mesh vertex bounds the lever arm in every configuration.
    """
    frames = robot.frames
    lever = np.zeros((7, len(links)))
    for j in range(7):
        root = int(robot.joint_frame[j])
        for s, (i, v) in enumerate(zip(links, vertices)):
            if not robot.moved_by[i, j]:
                continue
            reach, f = float(np.linalg.norm(v, axis=1).max()), int(i)
            while f != root:
                reach += float(np.linalg.norm(frames[f].origin[:3, 3]))
                f = frames[f].parent
            lever[j, s] = reach
    return lever
