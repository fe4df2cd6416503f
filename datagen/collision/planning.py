"""The planning collision checker: robot spheres against a world SDF, fast and differentiable, with a
precise tier for validity near contact.

Against a :class:`~datagen.world.scene.Scene` everything runs in one fused numba kernel per batch
(forward kinematics, a per-link broad phase that skips far primitives, the analytic SDF, the
activated cost and its gradient through the sphere-centre Jacobians). Against any other
:class:`~datagen.world.sdf.WorldSDF` (e.g. an ESDF from depth) the kernel computes sphere centres,
the world's ``.sdf`` is called once on all of them, and the kernel back-propagates.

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

import numba
import numpy as np

from datagen.collision.hullcheck import REACH, TOLERANCE, HullChecker, SurfaceChecker
from datagen.collision.observed import ObservedChecker, sphere_clearance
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
    the spheres alone.
    """

    def __init__(self, world: Scene | WorldSDF, robot: Robot | None = None, spheres: SphereModel | None = None,
                 precise: bool = True):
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
        self._chain = _chain_arrays(self.robot, self.spheres)
        self._empty_ext = (np.zeros((0, 0)), np.zeros((0, 0, 3)))
        # spheres on the fixed base touch the mount (MπNet's tabletop plate): world checks skip them
        self._moving = self.robot.moved_by[self.spheres.link].any(axis=1)

    # ------------------------------------------------------------------ configurations
    def sphere_centers(self, q: np.ndarray) -> np.ndarray:
        """Sphere centres in the base frame: ``q (N, 7)`` -> ``(N, M, 3)`` (numba FK)."""
        return _centers(check_q(q, batch=True), *self._chain[:4], *self._chain[6:8])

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
        a, b = q[seg], q[seg + 1]
        for depth in range(max_depth + 1):  # every open segment of one level in one call
            if len(a) == 0:
                return True
            n = len(a)
            step = (np.abs(b - a) @ self._lever).max(axis=1)
            # distances beyond 2δ decide nothing more: cap them there (fewer pairs to look at)
            limit = min(REACH, 2.0 * float(step.max()) + 2 * TOLERANCE)
            world, own = (d - TOLERANCE for d in self.precise.distances(np.concatenate([a, b]), limit))
            still = (world[:n] + world[n:] <= step) | (own[:n] + own[n:] <= 2 * step)
            a, b = a[still], b[still]
            if len(a) == 0:
                return True
            mid = 0.5 * (a + b)
            if depth == max_depth or not self.config_valid(mid).all():
                return False
            a, b = np.concatenate([a, mid]), np.concatenate([mid, b])
        return False

    @functools.cached_property
    def precise(self) -> HullChecker | ObservedChecker | SurfaceChecker | None:
        """The precise tier, built on first use: link hulls against the primitives of a Scene, or against
        the error balls of an observed surface (an ESDF made from views), hull surface points against any
        other world's SDF; None when turned off."""
        if not self._has_precise:
            return None
        if self.primitives is not None:
            return HullChecker(self.world, self.robot)
        if self._surface is not None:
            return ObservedChecker(self._surface, self.robot)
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
        B, T, _ = Q.shape
        configs = Q
        if swept and T > 1:
            configs = np.concatenate([Q, 0.5 * (Q[:, 1:] + Q[:, :-1])], axis=1)
        c, g = self._config_cost(configs.reshape(-1, DOF), activation, self_activation, self_weight)
        c, g = c.reshape(B, -1), g.reshape(B, -1, DOF)
        grad = g[:, :T].copy()
        if configs.shape[1] > T:  # a midpoint's gradient goes half to each neighbour
            grad[:, 1:] += 0.5 * g[:, T:]
            grad[:, :-1] += 0.5 * g[:, T:]
        return c.sum(1), grad

    def config_cost(self, q: np.ndarray, activation: float = 0.02, self_activation: float = 0.005,
                    self_weight: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Per-configuration cost ``q (N, 7)`` -> ``cost (N,)``, ``grad (N, 7)`` (as a one-waypoint trajectory)."""
        q = check_q(q, batch=True)
        if not (activation > 0 and self_activation > 0):
            raise ValueError(f"activation distances must be positive, got {activation}, {self_activation}")
        return self._config_cost(q, activation, self_activation, self_weight)

    # ------------------------------------------------------------------ kernels
    def _config_cost(self, q, activation, self_activation, self_weight):
        q = np.ascontiguousarray(q)
        if self.primitives is not None:
            p = self.primitives
            return _cost_grad(q, True, activation, self_activation, self_weight, *self._chain,
                              p.kind, p.center, p.rot, p.half, p.bound, *self._empty_ext)
        d, n = self._world_sdf(self.sphere_centers(q))
        cost, slope = _hinge_terms(activation - (d - self.spheres.radius), activation)
        ext_g = -slope[..., None] * n  # dcost/dcentre
        p = _NO_PRIMITIVES
        return _cost_grad(q, False, activation, self_activation, self_weight, *self._chain,
                          p.kind, p.center, p.rot, p.half, p.bound, cost, np.ascontiguousarray(ext_g))

    def _clearance(self, q, limit):
        if len(q) == 0:
            return np.zeros(0)
        q = np.ascontiguousarray(q)
        if self.primitives is not None:
            p = self.primitives
            return _clearance(q, limit, *self._chain, p.kind, p.center, p.rot, p.half, p.bound)
        p = _NO_PRIMITIVES
        own = _clearance(q, limit, *self._chain, p.kind, p.center, p.rot, p.half, p.bound)
        centers = self.sphere_centers(q)[:, self._moving]
        radius = self.spheres.radius[self._moving]
        if self._surface is not None:
            # the ESDF's zero level is only good to a voxel: validity asks the views' own patches
            cap = OBSERVED_REACH if not np.isfinite(limit) else min(OBSERVED_REACH, max(limit, 0.0) + 1e-3)
            return np.minimum(own, sphere_clearance(self._surface, centers, radius, cap, stop=limit))
        d, _ = self._world_sdf(centers)
        return np.minimum(own, (d - radius).min(1, initial=np.inf))

    def _world_sdf(self, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Call the world's ``.sdf`` on ``centers (N, M, 3)`` -> ``d (N, M)``, ``grad (N, M, 3)``."""
        N, M, _ = centers.shape
        d, g = self.world.sdf(check_points(centers.reshape(-1, 3)))
        d, g = np.asarray(d, dtype=np.float64), np.asarray(g, dtype=np.float64)
        if d.shape != (N * M,) or g.shape != (N * M, 3):
            raise ValueError(f"world.sdf must return d ({N * M},) and grad ({N * M}, 3); got {d.shape}, {g.shape}")
        if np.isnan(d).any() or not np.all(np.isfinite(g)):
            raise ValueError("world.sdf returned NaN distances or non-finite gradients")
        return d.reshape(N, M), g.reshape(N, M, 3)


_NO_PRIMITIVES = Primitives(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)),
                            np.zeros(0))


def _chain_arrays(robot: Robot, spheres: SphereModel) -> tuple:
    """Robot and sphere model as the kernels' arrays: ``origin (F,4,4)``, ``parent (F,)``,
    ``joint (F,)``, ``joint_frame (7,)``, ``moved (F,7)``, ``pairs (P,2)``, ``sphere_link (M,)``,
    ``sphere_center (M,3)``, ``sphere_radius (M,)``, per-frame bounding balls of the frame's
    spheres (``link_center (F,3)`` in the frame, ``link_radius (F,)``, -1 for frames without), and
    the spheres grouped by frame: frame f owns ``sphere_order[frame_start[f]:frame_start[f+1]]``;
    ``pairs`` are sorted by their frame pair, group g being ``pairs[pair_start[g]:pair_start[g+1]]``."""
    F = len(robot.frames)
    order = np.argsort(spheres.link, kind="stable")
    pairs = spheres.self_pairs[np.lexsort((spheres.link[spheres.self_pairs[:, 1]],
                                           spheres.link[spheres.self_pairs[:, 0]]))]
    frame_pair = spheres.link[pairs] if len(pairs) else np.zeros((0, 2), np.int64)
    new_group = np.ones(len(pairs), bool)
    new_group[1:] = np.any(frame_pair[1:] != frame_pair[:-1], axis=1)
    pair_start = np.append(np.flatnonzero(new_group), len(pairs))
    link_center, link_radius = np.zeros((F, 3)), np.full(F, -1.0)
    for f in np.unique(spheres.link):
        m = spheres.link == f
        lo = (spheres.center[m] - spheres.radius[m, None]).min(0)
        hi = (spheres.center[m] + spheres.radius[m, None]).max(0)
        link_center[f] = 0.5 * (lo + hi)
        link_radius[f] = np.max(np.linalg.norm(spheres.center[m] - link_center[f], axis=1) + spheres.radius[m])
    as_c = np.ascontiguousarray
    return (as_c(np.stack([f.origin for f in robot.frames])), np.array([f.parent for f in robot.frames]),
            np.array([f.joint for f in robot.frames]), as_c(robot.joint_frame, dtype=np.int64),
            as_c(robot.moved_by), as_c(pairs, dtype=np.int64), as_c(spheres.link, dtype=np.int64),
            as_c(spheres.center), as_c(spheres.radius), link_center, link_radius,
            np.searchsorted(spheres.link[order], np.arange(F + 1)), order, pair_start)


# ---------------------------------------------------------------------- numba kernels
@numba.njit(cache=True)
def _accumulate(Fl, Ml, f, x, y, z, gx, gy, gz):
    """Add a gradient ``g`` at point ``(x, y, z)`` of frame ``f`` to its force and moment sums."""
    Fl[f, 0] += gx
    Fl[f, 1] += gy
    Fl[f, 2] += gz
    Ml[f, 0] += y * gz - z * gy
    Ml[f, 1] += z * gx - x * gz
    Ml[f, 2] += x * gy - y * gx


@numba.njit(cache=True)
def _fixed(moved, f):
    """Frame ``f`` moves with no joint (the base, bolted to its mount): not tested against the world."""
    for j in range(moved.shape[1]):
        if moved[f, j]:
            return False
    return True


@numba.njit(cache=True)
def fk_frames(q, origin, parent, joint, T):
    """Forward kinematics of one configuration ``q (7,)`` into ``T (F, 3, 4)`` (rotation | translation)."""
    for i in range(origin.shape[0]):
        A = origin[i]
        j = joint[i]
        if j >= 0:  # origin @ Rz(q_j): mixes the first two columns
            c, s = np.cos(q[j]), np.sin(q[j])
            L = np.empty((3, 4))
            for r in range(3):
                L[r, 0] = A[r, 0] * c + A[r, 1] * s
                L[r, 1] = -A[r, 0] * s + A[r, 1] * c
                L[r, 2] = A[r, 2]
                L[r, 3] = A[r, 3]
        else:
            L = A[:3, :]
        p = parent[i]
        if p < 0:
            T[i] = L
        else:
            P = T[p]
            for r in range(3):
                for k in range(4):
                    v = P[r, 0] * L[0, k] + P[r, 1] * L[1, k] + P[r, 2] * L[2, k]
                    T[i, r, k] = v + P[r, 3] if k == 3 else v
    return T


@numba.njit(cache=True, inline="always")
def _apply(T, f, p, out, m):
    for r in range(3):
        out[m, r] = T[f, r, 0] * p[0] + T[f, r, 1] * p[1] + T[f, r, 2] * p[2] + T[f, r, 3]


@numba.njit(cache=True)
def _centers(q, origin, parent, joint, joint_frame, sphere_link, sphere_center):
    N, M = q.shape[0], sphere_link.shape[0]
    out = np.empty((N, M, 3))
    T = np.empty((origin.shape[0], 3, 4))
    for n in range(N):
        fk_frames(q[n], origin, parent, joint, T)
        for m in range(M):
            _apply(T, sphere_link[m], sphere_center[m], out[n], m)
    return out


@numba.njit(cache=True, inline="always")
def _hinge(p, eta):
    """Cost and slope of the activated penalty at violation ``p > 0``."""
    if p < eta:
        return p * p / (2.0 * eta), p / eta
    return p - 0.5 * eta, 1.0


@numba.njit(cache=True)
def _hinge_terms(p, eta):
    """:func:`_hinge` over an array of violations ``p`` (any sign) -> cost, slope (same shape)."""
    cost, slope = np.zeros(p.shape), np.zeros(p.shape)
    flat_p, flat_c, flat_s = p.ravel(), cost.ravel(), slope.ravel()
    for i in range(flat_p.shape[0]):
        if flat_p[i] > 0.0:
            flat_c[i], flat_s[i] = _hinge(flat_p[i], eta)
    return cost, slope


@numba.njit(cache=True)
def _frame_balls(T, link_center, link_radius, lc):
    """Base-frame centres ``lc (F, 3)`` of the frames' bounding balls (frames with spheres only)."""
    for f in range(T.shape[0]):
        if link_radius[f] >= 0:
            _apply(T, f, link_center[f], lc, f)


@numba.njit(cache=True, inline="always")
def _ball_gap(lc, link_radius, fa, fb):
    """Gap between the bounding balls of frames ``fa`` and ``fb`` (a lower bound of any sphere gap)."""
    dx, dy, dz = lc[fa, 0] - lc[fb, 0], lc[fa, 1] - lc[fb, 1], lc[fa, 2] - lc[fb, 2]
    return np.sqrt(dx * dx + dy * dy + dz * dz) - link_radius[fa] - link_radius[fb]


@numba.njit(cache=True)
def _near_primitives(lc, link_radius, kind, center, rot, half, bound, reach, near, n_near):
    """Per frame, the primitives that come within ``reach`` of the frame's bounding ball. The SDF is
    1-Lipschitz, so ``sdf(ball centre) - ball radius`` bounds every sphere's clearance from below —
    far tighter than bounding balls for the long thin boards of cubbies and dressers."""
    for f in range(lc.shape[0]):
        n_near[f] = 0
        if link_radius[f] < 0:
            continue
        for k in range(kind.shape[0]):
            dx, dy, dz = lc[f, 0] - center[k, 0], lc[f, 1] - center[k, 1], lc[f, 2] - center[k, 2]
            if np.sqrt(dx * dx + dy * dy + dz * dz) - link_radius[f] - bound[k] >= reach:
                continue
            d, _, _, _ = primitive_point_sdf(kind[k], center[k], rot[k], half[k], lc[f, 0], lc[f, 1], lc[f, 2])
            if d - link_radius[f] < reach:
                near[f, n_near[f]] = k
                n_near[f] += 1


@numba.njit(cache=True)
def _cost_grad(q, analytic, act, self_act, self_w, origin, parent, joint, joint_frame, moved, pairs,
               sphere_link, sphere_center, sphere_radius, link_center, link_radius, frame_start, sphere_order,
               pair_start, kind, center, rot, half, bound, ext_cost, ext_g):
    """Cost (N,) and gradient (N, 7) of configurations ``q (N, 7)``. World term analytic over the
    primitives when ``analytic``, else taken from ``ext_cost (N, M)`` / ``ext_g (N, M, 3)``."""
    N, F, M, K = q.shape[0], origin.shape[0], sphere_link.shape[0], kind.shape[0]
    cost = np.zeros(N)
    grad = np.zeros((N, 7))
    T = np.empty((F, 3, 4))
    c = np.empty((M, 3))
    Fl = np.empty((F, 3))  # per-frame sum of dcost/dcentre
    Ml = np.empty((F, 3))  # per-frame sum of centre x dcost/dcentre
    near = np.empty((F, max(K, 1)), np.int64)
    n_near = np.zeros(F, np.int64)
    lc = np.empty((F, 3))
    for n in range(N):
        fk_frames(q[n], origin, parent, joint, T)
        Fl[:] = 0.0
        Ml[:] = 0.0
        for m in range(M):
            _apply(T, sphere_link[m], sphere_center[m], c, m)
        total = 0.0
        _frame_balls(T, link_center, link_radius, lc)
        if analytic:
            _near_primitives(lc, link_radius, kind, center, rot, half, bound, act, near, n_near)
        for m in range(M):
            f = sphere_link[m]
            if _fixed(moved, f):
                continue
            x, y, z = c[m, 0], c[m, 1], c[m, 2]
            if analytic:
                cutoff = act + sphere_radius[m]
                best, bx, by, bz = cutoff, 0.0, 0.0, 0.0
                for i in range(n_near[f]):
                    k = near[f, i]
                    ex, ey, ez = x - center[k, 0], y - center[k, 1], z - center[k, 2]
                    if np.sqrt(ex * ex + ey * ey + ez * ez) - bound[k] >= best:
                        continue
                    d, gx, gy, gz = primitive_point_sdf(kind[k], center[k], rot[k], half[k], x, y, z)
                    if d < best:
                        best, bx, by, bz = d, gx, gy, gz
                if best >= cutoff:  # nothing within the activation distance
                    continue
                h, s = _hinge(act - (best - sphere_radius[m]), act)
                total += h
                gx, gy, gz = -s * bx, -s * by, -s * bz
            else:
                total += ext_cost[n, m]
                gx, gy, gz = ext_g[n, m, 0], ext_g[n, m, 1], ext_g[n, m, 2]
            _accumulate(Fl, Ml, f, x, y, z, gx, gy, gz)
        for g in range(pair_start.shape[0] - 1):
            if _ball_gap(lc, link_radius, sphere_link[pairs[pair_start[g], 0]],
                         sphere_link[pairs[pair_start[g], 1]]) >= self_act:
                continue  # the two frames' balls are apart: so are all their sphere pairs
            for i in range(pair_start[g], pair_start[g + 1]):
                a, b = pairs[i, 0], pairs[i, 1]
                vx, vy, vz = c[a, 0] - c[b, 0], c[a, 1] - c[b, 1], c[a, 2] - c[b, 2]
                L = np.sqrt(vx * vx + vy * vy + vz * vz)
                p = self_act - (L - sphere_radius[a] - sphere_radius[b])
                if p <= 0.0 or L < 1e-12:
                    continue
                h, s = _hinge(p, self_act)
                total += self_w * h
                k = -self_w * s / L  # dcost/dc_a = k v, dcost/dc_b = -k v
                for side, sign in ((a, 1.0), (b, -1.0)):
                    f = sphere_link[side]
                    gx, gy, gz = sign * k * vx, sign * k * vy, sign * k * vz
                    _accumulate(Fl, Ml, f, c[side, 0], c[side, 1], c[side, 2], gx, gy, gz)
        cost[n] = total
        # dc/dq_j = z_j x (c - o_j), so dcost/dq_j = z_j . (sum c x g - o_j x sum g) over moved frames
        for j in range(7):
            sF0 = sF1 = sF2 = sM0 = sM1 = sM2 = 0.0
            for f in range(F):
                if moved[f, j]:
                    sF0 += Fl[f, 0]
                    sF1 += Fl[f, 1]
                    sF2 += Fl[f, 2]
                    sM0 += Ml[f, 0]
                    sM1 += Ml[f, 1]
                    sM2 += Ml[f, 2]
            jf = joint_frame[j]
            ox, oy, oz = T[jf, 0, 3], T[jf, 1, 3], T[jf, 2, 3]
            tx = sM0 - (oy * sF2 - oz * sF1)
            ty = sM1 - (oz * sF0 - ox * sF2)
            tz = sM2 - (ox * sF1 - oy * sF0)
            grad[n, j] = T[jf, 0, 2] * tx + T[jf, 1, 2] * ty + T[jf, 2, 2] * tz
    return cost, grad


@numba.njit(cache=True)
def _clearance(q, limit, origin, parent, joint, joint_frame, moved, pairs, sphere_link, sphere_center,
               sphere_radius, link_center, link_radius, frame_start, sphere_order, pair_start,
               kind, center, rot, half, bound):
    """Minimum clearance (N,) over world (analytic primitives) and self pairs; a configuration stops
    early once it is known to be below ``limit``."""
    N, F, M, K = q.shape[0], origin.shape[0], sphere_link.shape[0], kind.shape[0]
    out = np.empty(N)
    T = np.empty((F, 3, 4))
    c = np.empty((M, 3))
    lc = np.empty((F, 3))
    for n in range(N):
        fk_frames(q[n], origin, parent, joint, T)
        for m in range(M):
            _apply(T, sphere_link[m], sphere_center[m], c, m)
        _frame_balls(T, link_center, link_radius, lc)
        best = np.inf
        for g in range(pair_start.shape[0] - 1):
            if _ball_gap(lc, link_radius, sphere_link[pairs[pair_start[g], 0]],
                         sphere_link[pairs[pair_start[g], 1]]) >= best:
                continue
            for i in range(pair_start[g], pair_start[g + 1]):
                a, b = pairs[i, 0], pairs[i, 1]
                vx, vy, vz = c[a, 0] - c[b, 0], c[a, 1] - c[b, 1], c[a, 2] - c[b, 2]
                best = min(best, np.sqrt(vx * vx + vy * vy + vz * vz) - sphere_radius[a] - sphere_radius[b])
        if K > 0 and best >= limit:
            for f in range(F):
                if frame_start[f] == frame_start[f + 1] or _fixed(moved, f):
                    continue
                for k in range(K):
                    dx, dy, dz = lc[f, 0] - center[k, 0], lc[f, 1] - center[k, 1], lc[f, 2] - center[k, 2]
                    if np.sqrt(dx * dx + dy * dy + dz * dz) - link_radius[f] - bound[k] >= best:
                        continue
                    dl, _, _, _ = primitive_point_sdf(kind[k], center[k], rot[k], half[k], lc[f, 0], lc[f, 1], lc[f, 2])
                    if dl - link_radius[f] >= best:  # 1-Lipschitz: no sphere of the frame is closer
                        continue
                    for i in range(frame_start[f], frame_start[f + 1]):
                        m = sphere_order[i]
                        ex, ey, ez = c[m, 0] - center[k, 0], c[m, 1] - center[k, 1], c[m, 2] - center[k, 2]
                        if np.sqrt(ex * ex + ey * ey + ez * ez) - bound[k] - sphere_radius[m] >= best:
                            continue
                        d, _, _, _ = primitive_point_sdf(kind[k], center[k], rot[k], half[k],
                                                         c[m, 0], c[m, 1], c[m, 2])
                        best = min(best, d - sphere_radius[m])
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
