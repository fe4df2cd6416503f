"""The planning collision checker: robot spheres against a world SDF, fast and differentiable, with a
precise tier for validity near contact.

Against a :class:`~datagen.world.scene.Scene` everything runs in one fused numba kernel per batch of
trajectories (forward kinematics, the swept midpoints, a per-link broad phase that skips far
primitives, the analytic SDF, the activated cost and its gradient through the sphere-centre
Jacobians). Against any other :class:`~datagen.world.sdf.WorldSDF` (e.g. an ESDF from depth) a kernel
computes sphere centres, the world's ``.sdf`` is called once on all of them, and the kernel
back-propagates. Costs are computed in float64 by default; ``cost_dtype=np.float32`` gives them within
1e-5 (relative) of it (tests/test_collision_precision.py) but not faster here — the loops run over a
frame's few spheres, too short for wider vectors — and the optimizer's stall test (relative decrease
1e-7) sits below float32's resolution, so labels change. Validity and distances are always float64.

The cost of one configuration (cuRobo-style) is ``sum_m h(activation - d_m)`` over spheres with
clearance ``d_m = sdf(c_m) - r_m``, plus ``self_weight * sum_p h(self_activation - d_p)`` over the
self-collision sphere pairs; ``h`` is a quadratic-then-linear hinge (C¹): ``p²/(2η)`` for ``p < η``,
``p - η/2`` beyond, with ``η`` the activation distance. A trajectory's cost sums its waypoints and,
when swept, the joint-space midpoints between consecutive waypoints (so a sphere cannot jump
through a thin obstacle between two waypoints unnoticed as easily).

The spheres cover the links, so they never call a colliding configuration free, but they bulge
1–2.5 cm out of them. Validity (``config_free`` / ``config_valid`` / ``path_valid``) therefore has two
tiers: what the spheres call clear is clear; what they flag is decided by the links' convex hulls
against the exact primitives of a Scene (:class:`~datagen.collision.hullcheck.HullChecker`), against the
error balls of the samples a depth view took (:class:`~datagen.collision.observed.ObservedChecker`), or by
points on those hulls against any other world's SDF (:class:`~datagen.collision.hullcheck.SurfaceChecker`).
The cost stays on the spheres.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numba
import numpy as np

from datagen.collision.hullcheck import REACH, TOLERANCE, HullChecker, SurfaceChecker, shared_checker
from datagen.collision.observed import ObservedChecker, occluded_clearance, sphere_clearance
from datagen.robot.model import Robot, check_q, default_robot
from datagen.robot.spheres import SphereModel, load_spheres
from datagen.world.observed import ObservedSurface
from datagen.world.scene import Scene
from datagen.world.sdf import Primitives, WorldSDF, check_points, primitive_point_sdf

DOF = 7
COARSE = 8  # path_valid looks at every COARSE-th configuration of a path first
OBSERVED_REACH = 0.05  # m: sphere clearances to an observed surface are capped here (farther decides nothing)


class PlanningChecker:
    """Sphere-model collision checks and costs in one world, with the precise validity tier.

    ``world``: a :class:`Scene` (analytic, fused path) or any :class:`WorldSDF`; ``robot`` and
    ``spheres`` default to the shared Panda and its fitted model; ``precise=False`` leaves validity to
    the spheres alone. ``cost_dtype``: the float type the costs and gradients are computed in, float64
    or float32 (see the module doc). Validity and sphere centres are always float64.
    """

    def __init__(self, world: Scene | WorldSDF, robot: Robot | None = None, spheres: SphereModel | None = None,
                 precise: bool = True, cost_dtype=np.float64):
        self.robot = robot or default_robot()
        self.spheres = spheres or load_spheres(self.robot)
        if isinstance(world, Scene):
            self.world, self.primitives = world, Primitives.of(world)
        elif isinstance(world, WorldSDF):
            self.world, self.primitives = world, None
        else:
            raise TypeError(f"expected a Scene or an object with .sdf(points), got {type(world).__name__}")
        self._has_precise = bool(precise)
        surface = getattr(world, "surface", None)
        self._surface = surface if isinstance(surface, ObservedSurface) else None
        self._occluded = getattr(world, "occluded", None) if self._surface is not None else None
        cost_dtype = np.dtype(cost_dtype)
        if cost_dtype not in (np.float32, np.float64):
            raise ValueError(f"cost_dtype must be float32 or float64, got {cost_dtype}")
        self._chain = _chain_arrays(self.robot, self.spheres, np.float64)
        self._cost_chain = self._chain if cost_dtype == np.float64 else _chain_arrays(self.robot, self.spheres,
                                                                                        cost_dtype)
        prims = self.primitives or _NO_PRIMITIVES
        self._prims, self._cost_prims = _packed(prims, np.float64), _packed(prims, cost_dtype)
        moving = len(self.spheres.radius) - self._chain.world0
        self._no_ext = (np.zeros((0, moving)), np.zeros((0, moving, 3)))

    # ------------------------------------------------------------------ configurations
    def sphere_centers(self, q: np.ndarray) -> np.ndarray:
        """Sphere centres in the base frame: ``q (N, 7)`` -> ``(N, M, 3)`` (numba FK, float64)."""
        q = np.ascontiguousarray(check_q(q, batch=True))
        out = np.empty((len(q), len(self.spheres.radius), 3))
        out[:, self._chain.order] = _centers(q[:, None], False, self._chain, 0)
        return out

    def config_distance(self, q: np.ndarray) -> np.ndarray:
        """Minimum signed clearance [m] over world and self pairs: ``q (N, 7)`` -> ``(N,)``.

        ``inf`` when there is nothing to collide with; against an observed surface (an ESDF made from
        views) the world's part is capped at ``OBSERVED_REACH``."""
        return self._clearance(check_q(q, batch=True), -np.inf)

    def config_free(self, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """``q (N, 7)`` -> ``(N,)`` bool: every clearance ``> margin`` [m] (joint limits not checked).

        The spheres decide where they are clear (they cover the links); configurations they flag go to
        the precise tier when there is one, which applies at least its own margin."""
        return self._tiers(check_q(q, batch=True), float(margin))[0]

    def _tiers(self, q: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
        """``(free (N,), flagged (N,))``: :meth:`config_free`, and which configurations the spheres did not
        clear (the precise tier decided those)."""
        flagged = ~(self._clearance(q, margin) > margin)
        ok = ~flagged
        near = np.flatnonzero(flagged)
        if len(near) and self.precise is not None:
            ok[near] = self.precise.config_free(q[near], max(margin, self.precise.margin))
        return ok, flagged

    def _all_free(self, q: np.ndarray) -> tuple[bool, np.ndarray]:
        """``(every configuration of q (N, 7) is config_free, flagged (N,))``, the verdict of :meth:`_tiers`
        at margin 0 found at less cost when it is False: every ``COARSE``-th configuration goes first, and
        the precise tier takes the flagged ones deepest (for the spheres) first, stopping at the first it
        finds colliding. Rejected paths mostly collide over many neighbouring configurations, so one
        precise check settles them; ``flagged`` is complete only when the verdict is True."""
        flagged = np.zeros(len(q), bool)
        coarse = np.zeros(len(q), bool)
        coarse[::COARSE] = True
        for part in (np.flatnonzero(coarse), np.flatnonzero(~coarse)):
            clear = self._clearance(q[part], 0.0)
            near = part[~(clear > 0.0)]
            flagged[near] = True
            if len(near) and self.precise is None:
                return False, flagged
            near = near[np.argsort(clear[~(clear > 0.0)], kind="stable")]
            start, size = 0, 1
            while start < len(near):  # blocks of 1, 4, 16, ...: one call per block, few blocks per path
                if not self.precise.config_free(q[near[start:start + size]], self.precise.margin).all():
                    return False, flagged
                start, size = start + size, 4 * size
        return True, flagged

    def config_valid(self, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """``q (N, 7)`` -> ``(N,)`` bool: inside the joint limits and :meth:`config_free`."""
        q = check_q(q, batch=True)
        ok = self.robot.limits.within(q)
        ok[ok] = self.config_free(q[ok], margin)
        return ok

    def explain(self, q: np.ndarray) -> str:
        """Why ``q (7,)`` is invalid for the planning model, '' if it is valid: the first joint outside its
        limits, or the collision (world or self) and its depth as the deciding tier measures it."""
        q = check_q(q)
        lim = self.robot.limits
        bad = np.flatnonzero((q < lim.lower) | (q > lim.upper))
        if len(bad):
            j = int(bad[0])
            return (f"outside the joint limits (joint {j + 1} at {q[j]:.4f} rad, range "
                    f"[{lim.lower[j]:.4f}, {lim.upper[j]:.4f}])")
        if self.config_free(q[None])[0]:
            return ""
        if self.precise is not None:
            world, own = (float(d[0]) for d in self.precise.distances(q[None]))
            which, d = ("world", world) if world <= own else ("self", own)
            depth = f"penetration {-d * 1000:.1f} mm" if d < 0 else f"clearance {d * 1000:.2f} mm < margin"
            return f"in collision for the planning model ({which}, {self.precise.name}: {depth})"
        d = self.config_distance(q[None])[0]
        return f"in collision for the planning model (spheres: clearance {d * 1000:.1f} mm)"

    def path_valid(self, q: np.ndarray, max_depth: int = 6) -> bool:
        """Is the polyline through ``q (K, 7)`` valid, its segments taken as straight joint-space lines?

        Waypoints must pass :meth:`config_valid`. A segment with both ends clear for the spheres is
        valid (their bulge covers the motion between checks, as for the sphere model alone). A segment
        with an end decided by the precise tier must be certified: no link point moves farther than
        ``δ = max_l (|Δq| @ lever)[l]`` along it, so it is free when the two ends' world distances sum
        to more than ``δ`` and their self distances to more than ``2δ``; otherwise it is halved, at
        most ``max_depth`` times."""
        q = check_q(q, batch=True)
        if not self.robot.limits.within(q).all():
            return False
        free, flagged = self._all_free(q)
        if not free:
            return False
        if self.precise is None or len(q) < 2:
            return True
        seg = np.flatnonzero(flagged[:-1] | flagged[1:])
        if len(seg) == 0:
            return True
        a, b = q[seg], q[seg + 1]
        # each configuration's distances are computed once: the ends shared by neighbouring segments, and a
        # halved segment's ends, are reused. A distance capped at an earlier level's larger limit still
        # bounds it from below, and (both ends being valid) certifies whatever a smaller cap would.
        ends = np.unique(np.concatenate([seg, seg + 1]))
        step = (np.abs(b - a) @ self._lever).max(axis=1)
        world, own = self._distances(q[ends], step)
        ia, ib = np.searchsorted(ends, seg), np.searchsorted(ends, seg + 1)
        wa, wb, oa, ob = world[ia], world[ib], own[ia], own[ib]
        for depth in range(max_depth + 1):  # every open segment of one level in one call
            still = (wa + wb <= step) | (oa + ob <= 2 * step)
            a, b, wa, wb, oa, ob, step = a[still], b[still], wa[still], wb[still], oa[still], ob[still], step[still]
            if len(a) == 0:
                return True
            mid = 0.5 * (a + b)
            if depth == max_depth or not self.config_valid(mid).all():
                return False
            wm, om = self._distances(mid, 0.5 * step)
            a, b = np.concatenate([a, mid]), np.concatenate([mid, b])
            wa, wb, oa, ob = np.concatenate([wa, wm]), np.concatenate([wm, wb]), np.concatenate([oa, om]), \
                np.concatenate([om, ob])
            step = (np.abs(b - a) @ self._lever).max(axis=1)
        return False

    def _distances(self, q: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The precise tier's world and self distances of ``q (N, 7)`` less ``TOLERANCE``, capped where they
        decide nothing more: beyond twice the largest motion bound ``step`` [m] of the segments they end."""
        limit = min(REACH, 2.0 * float(step.max()) + 2 * TOLERANCE)
        world, own = self.precise.distances(q, limit)
        return world - TOLERANCE, own - TOLERANCE

    @functools.cached_property
    def precise(self) -> HullChecker | ObservedChecker | SurfaceChecker | None:
        """The precise tier, built on first use: link hulls against the primitives of a Scene, or against
        the error balls of an observed surface (an ESDF made from views), hull surface points against any
        other world's SDF; None when turned off."""
        if not self._has_precise:
            return None
        if self.primitives is not None:
            return shared_checker(self.world, self.robot)
        if self._surface is not None:
            return ObservedChecker(self._surface, self.robot, occluded=self._occluded)
        return SurfaceChecker(self.world, self.robot)

    @functools.cached_property
    def _lever(self) -> np.ndarray:
        from datagen.collision.groundtruth import robot_geometry

        return robot_geometry(self.robot).lever

    def motion_valid(self, q0: np.ndarray, q1: np.ndarray, resolution: float = 0.01) -> bool:
        """Is the joint-space segment ``q0 (7,)`` -> ``q1 (7,)`` valid, checked at steps of at most
        ``resolution`` [rad] in every joint (both ends included), as :meth:`path_valid` takes them?"""
        return self.path_valid(_motion_states(q0, q1, resolution))

    def motion_states_valid(self, q0: np.ndarray, q1: np.ndarray, resolution: float = 0.01) -> bool:
        """Are the configurations :meth:`motion_valid` checks along ``q0 (7,)`` -> ``q1 (7,)`` all
        :meth:`config_valid`? The same states in one batched call (spheres first, the precise tier on the
        flagged ones, stopping at the first collision), without certifying the motion between them: a
        necessary condition of :meth:`motion_valid` at a fraction of its cost near contact (a lazy
        planner's edge check, the path certified after)."""
        q = _motion_states(q0, q1, resolution)
        if not self.robot.limits.within(q).all():
            return False
        return bool(self._all_free(q)[0])

    # ------------------------------------------------------------------ trajectories
    def trajectory_cost(self, Q: np.ndarray, activation: float = 0.02, swept: bool = True,
                        self_activation: float = 0.005, self_weight: float = 1.0
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Collision cost of trajectories ``Q (B, T, 7)`` -> ``cost (B,)``, ``grad (B, T, 7)`` = dcost/dQ.

        ``activation`` [m]: world clearance below which a sphere is penalised; ``swept`` adds the
        midpoints between waypoints; ``self_activation`` [m] and ``self_weight`` shape the
        self-collision term (see the module doc for the cost).
        """
        Q = np.asarray(Q, dtype=np.float64)
        if Q.ndim != 3 or Q.shape[-1] != DOF or Q.shape[1] < 1:
            raise ValueError(f"expected trajectories of shape (B, T, 7), got {Q.shape}")
        check_q(Q)
        if not (activation > 0 and self_activation > 0):
            raise ValueError(f"activation distances must be positive, got {activation}, {self_activation}")
        return self._cost(Q, bool(swept and Q.shape[1] > 1), activation, self_activation, self_weight)

    def config_cost(self, q: np.ndarray, activation: float = 0.02, self_activation: float = 0.005,
                    self_weight: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Per-configuration cost ``q (N, 7)`` -> ``cost (N,)``, ``grad (N, 7)`` (as a one-waypoint trajectory)."""
        q = check_q(q, batch=True)
        if not (activation > 0 and self_activation > 0):
            raise ValueError(f"activation distances must be positive, got {activation}, {self_activation}")
        cost, grad = self._cost(q[:, None], False, activation, self_activation, self_weight)
        return cost, grad[:, 0]

    # ------------------------------------------------------------------ kernels
    def _cost(self, Q, swept, activation, self_activation, self_weight):
        """Cost ``(B,)`` and gradient ``(B, T, 7)`` of trajectories ``Q (B, T, 7)`` (checked by the caller)."""
        Q = np.ascontiguousarray(Q, dtype=np.float64)
        ch = self._cost_chain
        cost, grad = np.zeros(len(Q)), np.zeros(Q.shape)
        if self.primitives is not None:
            ext_d, ext_g = self._no_ext
        else:
            ext_d, ext_g = self._world_sdf(_centers(Q, swept, ch, ch.world0))
        _cost_grad(Q, swept, activation, self_activation, self_weight, ch, self._cost_prims, ext_d, ext_g,
                   cost, grad)
        return cost, grad

    def _clearance(self, q, limit):
        if len(q) == 0:
            return np.zeros(0)
        q = np.ascontiguousarray(q)
        ch = self._chain
        if self.primitives is not None:
            return _clearance(q, limit, ch, self._prims)
        own = _clearance(q, limit, ch, self._prims)
        centers = _centers(q[:, None], False, ch, ch.world0)
        radius = ch.radius[ch.world0:]
        if self._surface is not None:
            # the ESDF's zero level is only good to a voxel: validity asks the views' own patches
            cap = OBSERVED_REACH if not np.isfinite(limit) else min(OBSERVED_REACH, max(limit, 0.0) + 1e-3)
            world = sphere_clearance(self._surface, centers, radius, cap, stop=limit)
            if self._occluded is not None:
                np.minimum(world, occluded_clearance(self._occluded, centers, radius), out=world)
            return np.minimum(own, world)
        d, _ = self._world_sdf(centers)
        return np.minimum(own, (d - radius).min(1, initial=np.inf))

    def _world_sdf(self, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Call the world's ``.sdf`` on ``centers (N, M, 3)`` -> ``d (N, M)``, ``grad (N, M, 3)``."""
        N, M, _ = centers.shape
        d, g = self.world.sdf(check_points(centers.reshape(-1, 3)))
        d, g = np.ascontiguousarray(d, dtype=np.float64), np.ascontiguousarray(g, dtype=np.float64)
        if d.shape != (N * M,) or g.shape != (N * M, 3):
            raise ValueError(f"world.sdf must return d ({N * M},) and grad ({N * M}, 3); got {d.shape}, {g.shape}")
        if np.isnan(d).any() or not np.all(np.isfinite(g)):
            raise ValueError("world.sdf returned NaN distances or non-finite gradients")
        return d.reshape(N, M), g.reshape(N, M, 3)


_NO_PRIMITIVES = Primitives(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)),
                            np.zeros(0))


class _Chain(NamedTuple):
    """The robot and its sphere model as the kernels' arrays, every float in one type ``F``.

    Frames (``Fr``): ``origin (Fr, 3, 4)`` F, each frame's transform from its parent at q = 0 (rotation |
    translation); ``parent (Fr,)`` (-1: the base) and ``joint (Fr,)`` (-1: none) int64; ``joint_frame (7,)``
    the frame on each joint's axis; ``deepest (Fr,)`` the last joint that moves each frame (-1: none; the
    chain is serial, so joints ``0..deepest[f]`` move frame f).
    Spheres (``M``), sorted — those on fixed frames first, then by frame: sphere ``i`` is the model's
    ``order[i]``; frame f holds spheres ``lo[f]:hi[f]``; spheres ``world0:`` move, and only they meet the
    world (the fixed base rests on its mount); ``local (M, 3)`` F centres in their frame, ``radius (M,)`` F.
    ``ball_center (Fr, 3)`` F (in the frame) and ``ball_radius (Fr,)`` F (-1 without spheres): a ball
    round each frame's spheres, for the broad phase. Self pairs, in two levels for the broad phase: group
    g, between frames ``pair_frames[g] = (fa, fb)`` (fa the one with more spheres), holds the runs
    ``group_run[g]:group_run[g+1]``; run r pairs sphere ``run_sphere[r]`` of fa with the spheres
    ``other[run_start[r]:run_start[r+1]]`` of fb."""

    origin: np.ndarray
    parent: np.ndarray
    joint: np.ndarray
    joint_frame: np.ndarray
    deepest: np.ndarray
    order: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    world0: int
    local: np.ndarray
    radius: np.ndarray
    ball_center: np.ndarray
    ball_radius: np.ndarray
    pair_frames: np.ndarray
    group_run: np.ndarray
    run_sphere: np.ndarray
    run_start: np.ndarray
    other: np.ndarray


def _chain_arrays(robot: Robot, spheres: SphereModel, dtype) -> _Chain:
    """:class:`_Chain` of ``robot`` and ``spheres`` in float type ``dtype``."""
    n_frames = len(robot.frames)
    moving = robot.moved_by.any(axis=1)
    deepest = np.where(moving, DOF - 1 - np.argmax(robot.moved_by[:, ::-1], axis=1), -1)
    if not np.array_equal(robot.moved_by, np.arange(DOF) <= deepest[:, None]):
        raise ValueError("the planning kernels take a serial chain: each joint moves every frame its successors move")
    order = np.lexsort((spheres.link, moving[spheres.link]))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    link = spheres.link[order]
    lo, hi = np.zeros(n_frames, np.int64), np.zeros(n_frames, np.int64)
    ball_center, ball_radius = np.zeros((n_frames, 3)), np.full(n_frames, -1.0)
    for f in np.unique(link):
        at = np.flatnonzero(link == f)
        lo[f], hi[f] = at[0], at[-1] + 1
        c, r = spheres.center[order[at]], spheres.radius[order[at]]
        ball_center[f] = 0.5 * ((c - r[:, None]).min(0) + (c + r[:, None]).max(0))
        ball_radius[f] = np.max(np.linalg.norm(c - ball_center[f], axis=1) + r)
    pairs = rank[spheres.self_pairs].reshape(-1, 2)
    count = hi - lo
    swap = count[link[pairs[:, 1]]] > count[link[pairs[:, 0]]]  # the frame with more spheres first
    pairs[swap] = pairs[swap][:, ::-1]
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0], link[pairs[:, 1]], link[pairs[:, 0]]))]
    frames = link[pairs]
    new_group = np.ones(len(pairs), bool)
    new_group[1:] = np.any(frames[1:] != frames[:-1], axis=1)
    new_run = new_group.copy()
    new_run[1:] |= pairs[1:, 0] != pairs[:-1, 0]
    runs = np.flatnonzero(new_run)
    group_run = np.searchsorted(np.cumsum(new_group)[runs] - 1, np.arange(new_group.sum() + 1))
    as_f = functools.partial(np.ascontiguousarray, dtype=dtype)
    as_i = functools.partial(np.ascontiguousarray, dtype=np.int64)
    return _Chain(as_f(np.stack([f.origin[:3] for f in robot.frames])), as_i([f.parent for f in robot.frames]),
                  as_i([f.joint for f in robot.frames]), as_i(robot.joint_frame), as_i(deepest),
                  as_i(order), lo, hi, int(np.sum(~moving[link])), as_f(spheres.center[order]),
                  as_f(spheres.radius[order]), as_f(ball_center), as_f(ball_radius),
                  as_i(frames[new_group].reshape(-1, 2)), as_i(group_run), as_i(pairs[runs, 0]),
                  as_i(np.append(runs, len(pairs))), as_i(pairs[:, 1]))


def _packed(primitives: Primitives, dtype) -> tuple:
    """A scene's primitives as the kernels' tuple ``(kind, center, rot, half, bound, balls)`` in float type
    ``dtype``; ``balls (4, K)`` = centre x, y, z and bound per primitive, laid out for vector loops."""
    p = primitives
    return (p.kind,) + tuple(np.ascontiguousarray(a, dtype=dtype) for a in
                             (p.center, p.rot, p.half, p.bound, np.concatenate([p.center.T, p.bound[None]])))


# ---------------------------------------------------------------------- numba kernels
# Every kernel is generic in the float type of its chain (the cost's ``cost_dtype``; float64 for validity
# and centres): constants are made in that type (``F(0.5)``) so that float32 code stays float32.
# Scratch arrays are allocated once per call and indexed, never sliced, in the loops (a slice is a new
# array object, counted by reference); values reused in a loop are held in locals. The
# per-configuration steps are inlined into the kernels (numba's inline="always"): a call passes the
# chain's many arrays and costs as much as a small step itself.
@numba.njit(cache=True, inline="always")
def _fk(qv, origin, parent, joint, T):
    """Frames of one configuration ``qv (7,)`` float64 into ``T (Fr, 3, 4)`` (rotation | translation),
    in the chain's float type (chain arrays as in :class:`_Chain`)."""
    F = T.dtype.type
    A = origin
    for i in range(A.shape[0]):
        a00, a01, a02, a03 = A[i, 0, 0], A[i, 0, 1], A[i, 0, 2], A[i, 0, 3]
        a10, a11, a12, a13 = A[i, 1, 0], A[i, 1, 1], A[i, 1, 2], A[i, 1, 3]
        a20, a21, a22, a23 = A[i, 2, 0], A[i, 2, 1], A[i, 2, 2], A[i, 2, 3]
        j = joint[i]
        if j >= 0:  # origin @ Rz(q_j): mixes the first two columns
            c, s = F(np.cos(qv[j])), F(np.sin(qv[j]))
            a00, a01 = a00 * c + a01 * s, a01 * c - a00 * s
            a10, a11 = a10 * c + a11 * s, a11 * c - a10 * s
            a20, a21 = a20 * c + a21 * s, a21 * c - a20 * s
        p = parent[i]
        if p < 0:
            T[i, 0, 0], T[i, 0, 1], T[i, 0, 2], T[i, 0, 3] = a00, a01, a02, a03
            T[i, 1, 0], T[i, 1, 1], T[i, 1, 2], T[i, 1, 3] = a10, a11, a12, a13
            T[i, 2, 0], T[i, 2, 1], T[i, 2, 2], T[i, 2, 3] = a20, a21, a22, a23
        else:
            for r in range(3):
                p0, p1, p2, p3 = T[p, r, 0], T[p, r, 1], T[p, r, 2], T[p, r, 3]
                T[i, r, 0] = p0 * a00 + p1 * a10 + p2 * a20
                T[i, r, 1] = p0 * a01 + p1 * a11 + p2 * a21
                T[i, r, 2] = p0 * a02 + p1 * a12 + p2 * a22
                T[i, r, 3] = p0 * a03 + p1 * a13 + p2 * a23 + p3


@numba.njit(cache=True, inline="always")
def _scratch(origin, radius):
    """Per-configuration scratch in the chain's float type: frames ``(Fr, 3, 4)``, sphere centres
    ``(3, M)``, frame-ball centres ``(Fr, 3)``."""
    Fr, M, dtype = origin.shape[0], radius.shape[0], radius.dtype
    return np.empty((Fr, 3, 4), dtype), np.empty((3, M), dtype), np.empty((Fr, 3), dtype)


@numba.njit(cache=True, inline="always")
def _place(T, lo, hi, local, ball_center, ball_radius, c, lc):
    """Sphere centres ``c (3, M)`` (sorted) and frame-ball centres ``lc (Fr, 3)`` in the base frame."""
    loc = local
    for f in range(T.shape[0]):
        r00, r01, r02, t0 = T[f, 0, 0], T[f, 0, 1], T[f, 0, 2], T[f, 0, 3]
        r10, r11, r12, t1 = T[f, 1, 0], T[f, 1, 1], T[f, 1, 2], T[f, 1, 3]
        r20, r21, r22, t2 = T[f, 2, 0], T[f, 2, 1], T[f, 2, 2], T[f, 2, 3]
        for i in range(lo[f], hi[f]):
            x, y, z = loc[i, 0], loc[i, 1], loc[i, 2]
            c[0, i] = r00 * x + r01 * y + r02 * z + t0
            c[1, i] = r10 * x + r11 * y + r12 * z + t1
            c[2, i] = r20 * x + r21 * y + r22 * z + t2
        if ball_radius[f] >= 0:
            x, y, z = ball_center[f, 0], ball_center[f, 1], ball_center[f, 2]
            lc[f, 0] = r00 * x + r01 * y + r02 * z + t0
            lc[f, 1] = r10 * x + r11 * y + r12 * z + t1
            lc[f, 2] = r20 * x + r21 * y + r22 * z + t2


@numba.njit(cache=True, inline="always")
def _hinge(p, eta, half):
    """Cost and slope of the activated penalty at violation ``p > 0`` (``half`` = 0.5 in p's type)."""
    if p < eta:
        return p * p / (eta + eta), p / eta
    return p - half * eta, eta / eta


@numba.njit(cache=True, inline="always")
def _apart(ax, ay, az, bx, by, bz, reach):
    """``|a - b| >= |reach|`` (so ``>= reach``), without a square root."""
    dx, dy, dz = ax - bx, ay - by, az - bz
    return dx * dx + dy * dy + dz * dz >= reach * reach


@numba.njit(cache=True, inline="always")
def _nearest(lo, hi, world0, ball_radius, prims, c, lc, reach, d, nrm, near):
    """Per moving sphere i the nearest primitive's distance ``d[i]`` from its centre and its unit gradient
    ``nrm[:, i]``, where one comes within ``reach`` of the sphere's surface (else ``d[i] = inf``);
    ``near (K,)`` int32 scratch.

    Broad phase per frame: the primitives' bounding balls against the frame's ball (one vector loop
    over the primitives), then the SDF at the frame ball's centre — the SDF is 1-Lipschitz, so
    ``sdf(ball centre) - ball radius`` bounds every sphere's clearance from below, far tighter than
    bounding balls for the long thin boards of cubbies."""
    kind, center, rot, half, _, balls = prims
    for i in range(world0, d.shape[0]):
        d[i] = np.inf
    for f in range(lc.shape[0]):
        if hi[f] <= max(lo[f], world0):
            continue  # no moving spheres
        x, y, z, R = lc[f, 0], lc[f, 1], lc[f, 2], ball_radius[f]
        hits = 0
        for k in range(kind.shape[0]):
            dx, dy, dz, lim = x - balls[0, k], y - balls[1, k], z - balls[2, k], R + reach + balls[3, k]
            near[k] = dx * dx + dy * dy + dz * dz < lim * lim
            hits += near[k]
        if hits == 0:
            continue
        for k in range(kind.shape[0]):
            if near[k] == 0:
                continue
            dl, _, _, _ = primitive_point_sdf(kind, center, rot, half, k, x, y, z)
            if dl - R >= reach:
                continue
            for i in range(lo[f], hi[f]):  # branch-free body: vectorises over the frame's spheres
                dk, gx, gy, gz = primitive_point_sdf(kind, center, rot, half, k, c[0, i], c[1, i], c[2, i])
                closer = dk < d[i]
                d[i] = dk if closer else d[i]
                nrm[0, i] = gx if closer else nrm[0, i]
                nrm[1, i] = gy if closer else nrm[1, i]
                nrm[2, i] = gz if closer else nrm[2, i]


@numba.njit(cache=True, inline="always")
def _self_term(pair_frames, group_run, run_sphere, run_start, other, radius, ball_radius, c, lc, act, w, half, Fl,
               Ml):
    """Self-collision cost ``w * sum h(act - gap)`` over the sphere pairs and the number of pairs within
    ``act``, their force and moment sums added to ``Fl, Ml (Fr, 3)``. Broad phase: the frames' balls,
    then each sphere against the other frame's ball."""
    zero = half - half
    total, hits = zero, 0
    for g in range(pair_frames.shape[0]):
        fa, fb = pair_frames[g, 0], pair_frames[g, 1]
        bx, by, bz, R = lc[fb, 0], lc[fb, 1], lc[fb, 2], ball_radius[fb]
        if _apart(lc[fa, 0], lc[fa, 1], lc[fa, 2], bx, by, bz, ball_radius[fa] + R + act):
            continue
        sx = sy = sz = mx = my = mz = zero
        for r in range(group_run[g], group_run[g + 1]):
            a = run_sphere[r]
            x, y, z, ra = c[0, a], c[1, a], c[2, a], radius[a]
            if _apart(x, y, z, bx, by, bz, ra + R + act):
                continue
            for k in range(run_start[r], run_start[r + 1]):
                e = other[k]
                vx, vy, vz = x - c[0, e], y - c[1, e], z - c[2, e]
                dist = np.sqrt(vx * vx + vy * vy + vz * vz)
                p = act - (dist - ra - radius[e])
                if p > zero and dist > zero:
                    hits += 1
                    h, s = _hinge(p, act, half)
                    total += w * h
                    q = -w * s / dist  # dcost/dc_a = q v, dcost/dc_e = -q v
                    gx, gy, gz = q * vx, q * vy, q * vz
                    sx, sy, sz = sx + gx, sy + gy, sz + gz
                    mx, my, mz = mx + y * gz - z * gy, my + z * gx - x * gz, mz + x * gy - y * gx
        # frame fb gets the opposite force and the opposite moment: c_e x g = c_a x g - v x g, v ∥ g
        Fl[fa, 0], Fl[fa, 1], Fl[fa, 2] = Fl[fa, 0] + sx, Fl[fa, 1] + sy, Fl[fa, 2] + sz
        Ml[fa, 0], Ml[fa, 1], Ml[fa, 2] = Ml[fa, 0] + mx, Ml[fa, 1] + my, Ml[fa, 2] + mz
        Fl[fb, 0], Fl[fb, 1], Fl[fb, 2] = Fl[fb, 0] - sx, Fl[fb, 1] - sy, Fl[fb, 2] - sz
        Ml[fb, 0], Ml[fb, 1], Ml[fb, 2] = Ml[fb, 0] - mx, Ml[fb, 1] - my, Ml[fb, 2] - mz
    return total, hits


@numba.njit(cache=True)
def _cost_grad(Q, swept, act, self_act, self_w, ch, prims, ext_d, ext_g, cost, grad):
    """Collision cost of trajectories ``Q (B, T, 7)`` float64 into ``cost (B,)`` and its gradient
    ``grad (B, T, 7)`` (both float64, zeroed by the caller), computed in the chain's float type.

    Configurations per trajectory: the T waypoints, then (``swept``) the T-1 midpoints. World term:
    analytic over ``prims`` (the packed primitives), or, when ``ext_d`` has rows, the world's distances
    ``ext_d (B*C, M - world0)`` and gradients ``ext_g (B*C, M - world0, 3)`` at the moving spheres of
    every configuration (C per trajectory, in that order)."""
    # the chain's fields read once: reading one in a loop costs a reference count each time
    origin, parent, joint, joint_frame, deepest = ch.origin, ch.parent, ch.joint, ch.joint_frame, ch.deepest
    lo, hi, world0, local, radius, ball_center, ball_radius = (ch.lo, ch.hi, ch.world0, ch.local, ch.radius,
                                                               ch.ball_center, ch.ball_radius)
    pair_frames, group_run, run_sphere, run_start, other = (ch.pair_frames, ch.group_run, ch.run_sphere,
                                                            ch.run_start, ch.other)
    F = radius.dtype.type
    zero, half = F(0.0), F(0.5)
    act, self_act, self_w = F(act), F(self_act), F(self_w)
    B, T = Q.shape[0], Q.shape[1]
    C = T + (T - 1 if swept else 0)
    Fr, M, w0 = origin.shape[0], radius.shape[0], world0
    external = ext_d.shape[0] > 0
    dtype = radius.dtype
    qv, gq = np.empty(7), np.empty(7)
    Tf, c, lc = _scratch(origin, radius)
    d, nrm, near = np.empty(M, dtype), np.empty((3, M), dtype), np.empty(prims[0].shape[0], np.int32)
    Fl, Ml = np.empty((Fr, 3), dtype), np.empty((Fr, 3), dtype)  # per frame: sum of dcost/dcentre, of centre x it
    for b in range(B):
        for t in range(C):
            if t < T:
                for j in range(7):
                    qv[j] = Q[b, t, j]
            else:
                for j in range(7):
                    qv[j] = 0.5 * (Q[b, t - T, j] + Q[b, t - T + 1, j])
            _fk(qv, origin, parent, joint, Tf)
            _place(Tf, lo, hi, local, ball_center, ball_radius, c, lc)
            # world: the activated hinge of each moving sphere's clearance
            if external:
                n = b * C + t
                for i in range(w0, M):
                    d[i] = F(ext_d[n, i - w0])
                    for r in range(3):
                        nrm[r, i] = F(ext_g[n, i - w0, r])
            else:
                _nearest(lo, hi, world0, ball_radius, prims, c, lc, act, d, nrm, near)
            total, hits = zero, 0
            for f in range(Fr):
                sx = sy = sz = mx = my = mz = zero
                for i in range(max(lo[f], w0), hi[f]):
                    p = act - (d[i] - radius[i])
                    if p > zero:
                        hits += 1
                        h, s = _hinge(p, act, half)
                        total += h
                        gx, gy, gz = -s * nrm[0, i], -s * nrm[1, i], -s * nrm[2, i]
                        x, y, z = c[0, i], c[1, i], c[2, i]
                        sx, sy, sz = sx + gx, sy + gy, sz + gz
                        mx, my, mz = mx + y * gz - z * gy, my + z * gx - x * gz, mz + x * gy - y * gx
                Fl[f, 0], Fl[f, 1], Fl[f, 2], Ml[f, 0], Ml[f, 1], Ml[f, 2] = sx, sy, sz, mx, my, mz
            own, own_hits = _self_term(pair_frames, group_run, run_sphere, run_start, other, radius, ball_radius, c,
                                       lc, self_act, self_w, half, Fl, Ml)
            cost[b] += total + own
            if hits + own_hits == 0:
                continue  # nothing within reach: a zero gradient
            _joint_grad(Tf, deepest, joint_frame, Fl, Ml, gq)
            if t < T:
                for j in range(7):
                    grad[b, t, j] += gq[j]
            else:  # a midpoint's gradient goes half to each neighbour
                for j in range(7):
                    grad[b, t - T, j] += 0.5 * gq[j]
                    grad[b, t - T + 1, j] += 0.5 * gq[j]


@numba.njit(cache=True, inline="always")
def _joint_grad(T, deepest, joint_frame, Fl, Ml, gq):
    """``gq (7,)`` float64 = dcost/dq from the frames' force and moment sums ``Fl, Ml (Fr, 3)``:
    dc/dq_j = z_j x (c - o_j), so dcost/dq_j = z_j . (sum c x g - o_j x sum g) over the frames j moves —
    on a serial chain those of joints j..6, summed from the hand down."""
    F = T.dtype.type
    sF0 = sF1 = sF2 = sM0 = sM1 = sM2 = F(0.0)
    for j in range(6, -1, -1):
        for f in range(T.shape[0]):
            if deepest[f] == j:
                sF0, sF1, sF2 = sF0 + Fl[f, 0], sF1 + Fl[f, 1], sF2 + Fl[f, 2]
                sM0, sM1, sM2 = sM0 + Ml[f, 0], sM1 + Ml[f, 1], sM2 + Ml[f, 2]
        jf = joint_frame[j]
        ox, oy, oz = T[jf, 0, 3], T[jf, 1, 3], T[jf, 2, 3]
        tx = sM0 - (oy * sF2 - oz * sF1)
        ty = sM1 - (oz * sF0 - ox * sF2)
        tz = sM2 - (ox * sF1 - oy * sF0)
        gq[j] = T[jf, 0, 2] * tx + T[jf, 1, 2] * ty + T[jf, 2, 2] * tz


@numba.njit(cache=True)
def _centers(Q, swept, ch, first):
    """Centres ``(B*C, M - first, 3)`` float64 of the sorted spheres ``first:`` at the configurations of
    ``Q (B, T, 7)`` (waypoints, then with ``swept`` the midpoints: C per trajectory)."""
    origin, parent, joint, lo, hi, local, radius, ball_center, ball_radius = (
        ch.origin, ch.parent, ch.joint, ch.lo, ch.hi, ch.local, ch.radius, ch.ball_center, ch.ball_radius)
    B, T, M = Q.shape[0], Q.shape[1], radius.shape[0]
    C = T + (T - 1 if swept else 0)
    out = np.empty((B * C, M - first, 3))
    qv = np.empty(7)
    Tf, c, lc = _scratch(origin, radius)
    for b in range(B):
        for t in range(C):
            for j in range(7):
                qv[j] = Q[b, t, j] if t < T else 0.5 * (Q[b, t - T, j] + Q[b, t - T + 1, j])
            _fk(qv, origin, parent, joint, Tf)
            _place(Tf, lo, hi, local, ball_center, ball_radius, c, lc)
            for i in range(first, M):
                for r in range(3):
                    out[b * C + t, i - first, r] = c[r, i]
    return out


@numba.njit(cache=True)
def _clearance(q, limit, ch, prims):
    """Minimum clearance (N,) over world (analytic primitives) and self pairs of configurations ``q (N, 7)``
    float64; a configuration stops early once it is known to be below ``limit``."""
    origin, parent, joint, lo, hi, world0, local, radius, ball_center, ball_radius = (
        ch.origin, ch.parent, ch.joint, ch.lo, ch.hi, ch.world0, ch.local, ch.radius, ch.ball_center, ch.ball_radius)
    pair_frames, group_run, run_sphere, run_start, other = (ch.pair_frames, ch.group_run, ch.run_sphere,
                                                            ch.run_start, ch.other)
    kind, center, rot, half, bound, _ = prims
    N, Fr, K = q.shape[0], origin.shape[0], kind.shape[0]
    out = np.empty(N)
    qv = np.empty(7)
    Tf, c, lc = _scratch(origin, radius)
    for n in range(N):
        for j in range(7):
            qv[j] = q[n, j]
        _fk(qv, origin, parent, joint, Tf)
        _place(Tf, lo, hi, local, ball_center, ball_radius, c, lc)
        best = np.inf
        for g in range(pair_frames.shape[0]):
            fa, fb = pair_frames[g, 0], pair_frames[g, 1]
            bx, by, bz, R = lc[fb, 0], lc[fb, 1], lc[fb, 2], ball_radius[fb]
            if best < np.inf and _apart(lc[fa, 0], lc[fa, 1], lc[fa, 2], bx, by, bz, ball_radius[fa] + R + best):
                continue
            for r in range(group_run[g], group_run[g + 1]):
                a = run_sphere[r]
                x, y, z, ra = c[0, a], c[1, a], c[2, a], radius[a]
                if best < np.inf and _apart(x, y, z, bx, by, bz, ra + R + best):
                    continue
                for k in range(run_start[r], run_start[r + 1]):
                    e = other[k]
                    vx, vy, vz = x - c[0, e], y - c[1, e], z - c[2, e]
                    best = min(best, np.sqrt(vx * vx + vy * vy + vz * vz) - ra - radius[e])
        if K > 0 and best >= limit:
            for f in range(Fr):
                if hi[f] <= max(lo[f], world0):
                    continue
                x, y, z, R = lc[f, 0], lc[f, 1], lc[f, 2], ball_radius[f]
                for k in range(K):
                    dx, dy, dz = x - center[k, 0], y - center[k, 1], z - center[k, 2]
                    if np.sqrt(dx * dx + dy * dy + dz * dz) - R - bound[k] >= best:
                        continue
                    dl, _, _, _ = primitive_point_sdf(kind, center, rot, half, k, x, y, z)
                    if dl - R >= best:  # 1-Lipschitz: no sphere of the frame is closer
                        continue
                    for i in range(lo[f], hi[f]):
                        ex, ey, ez = c[0, i] - center[k, 0], c[1, i] - center[k, 1], c[2, i] - center[k, 2]
                        if np.sqrt(ex * ex + ey * ey + ez * ez) - bound[k] - radius[i] >= best:
                            continue
                        d, _, _, _ = primitive_point_sdf(kind, center, rot, half, k, c[0, i], c[1, i], c[2, i])
                        best = min(best, d - radius[i])
                if best < limit:
                    break
        out[n] = best
    return out


def _motion_states(q0: np.ndarray, q1: np.ndarray, resolution: float) -> np.ndarray:
    """The configurations ``(n + 1, 7)`` along ``q0 (7,)`` -> ``q1 (7,)`` at steps of at most ``resolution``
    [rad] in every joint, both ends included."""
    q0, q1 = check_q(q0), check_q(q1)
    if q0.shape != (DOF,) or q1.shape != (DOF,):
        raise ValueError(f"expected two configurations of shape (7,), got {q0.shape} and {q1.shape}")
    if not resolution > 0:
        raise ValueError(f"resolution must be positive, got {resolution}")
    n = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / resolution)))
    return q0 + np.linspace(0.0, 1.0, n + 1)[:, None] * (q1 - q0)
