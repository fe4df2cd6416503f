"""A cuRobo-style trajectory optimizer on the CPU: batched L-BFGS over 32×7 waypoint trajectories.

Structure of a trajectory ``Q (T, 7)``: the first ``pin`` waypoints are the start and the last ``pin``
one free goal configuration. With ``PIN = 3`` velocity and acceleration (backward differences, as in
:mod:`datagen.robot.derivatives`) are zero at both ends of ``Q`` itself; every cost takes the trajectory
executed from rest to rest, so with fewer (the expert's re-optimization holds one) it leaves rest from
its first waypoint. The free variables per seed are waypoints pin..T-pin-1 and the goal block,
``x (T-2pin+1, 7)``.

Costs: the goal pose of the last waypoint (pseudo-Huber of the position error and of the rotation
angle, θ² ≈ ``3 - tr(R_goalᵀ R)``); smoothness (acceleration² and jerk² of unit-step differences);
hinges on joint positions and on velocity/acceleration (optionally jerk) at each seed's dt, by default
the longest; world + self collision from ``PlanningChecker.trajectory_cost`` (activation distance,
swept midpoints).

Every seed runs its own L-BFGS, preconditioned by the inverse smoothness Hessian. A step is chosen
per seed among ``line_search`` scales, all candidates evaluated in one batched call; a step that
decreases nothing shrinks that seed's trust factor tenfold and restarts its history. Seeds may
belong to different problems (start, goal, checker), so one call amortises the per-call overhead.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from datagen.planning.timing import DT_BOUNDS, choose_dt, smoothstep
from datagen.robot.derivatives import REST_PAD
from datagen.robot.model import Robot, check_q, default_robot
from datagen.robot.transforms import pose_error, quat_to_matrix
from datagen.world.types import T_WAYPOINTS

if TYPE_CHECKING:
    from datagen.collision.planning import PlanningChecker

PIN = 3  # waypoints equal to the start (and to the goal) at each end


@dataclass(frozen=True)
class OptimizerConfig:
    """Weights and schedule. Costs use unit-step differences (rad), metres and radians."""

    iterations: int = 100
    history: int = 15  # L-BFGS memory
    # step scales tried in parallel; cuRobo uses (0.1, 0.3, 0.7, 1.0): measured here, one unit step
    # with a trust factor solves as many problems at a quarter of the collision evaluations
    line_search: tuple[float, ...] = (1.0,)
    max_step: float = 0.3  # rad, largest change of any variable in one step
    w_position: float = 2e4  # per m, on sqrt(|δt|² + eps²) - eps
    position_eps: float = 1e-3  # m
    # per rad, on sqrt(θ² + eps²) - eps with θ² ≈ 3 - tr(R_goalᵀ R); at 2e3 seeds 8–47° off turned too
    # slowly (free space: 1 of 12 within 2.86° after 25 iterations; 9 of 12 at 1e4)
    w_rotation: float = 1e4
    rotation_eps: float = 1e-2  # rad
    w_acceleration: float = 30.0
    w_jerk: float = 3.0
    w_bounds: float = 1e3  # hinge² on joint positions
    bound_margin: float = 0.01  # fraction of the joint range kept free of the hinge
    w_velocity: float = 1e4  # hinge² on unit-step velocity and acceleration
    velocity_fraction: float = 0.8  # allowed: this × (vmax × longest dt, amax × longest dt²)
    jerk_cap: float | None = None  # rad/s³ at each seed's dt, on the same hinge (None: none)
    w_collision: float = 1e3  # on PlanningChecker.trajectory_cost (hinge in metres)
    activation: float = 0.02  # m, collision activation distance
    swept: bool = True
    precond_ridge: float = 1e-2  # relative ridge of the smoothness preconditioner
    # pose error (m, rad) of a typical seed, where the preconditioner takes the pose cost's curvature
    # (~ w / error for the pseudo-Huber); taking it at zero error (w / eps) made goal steps 100x too
    # short: seeds that end 3 cm / 20° off (learned seeds) rarely reached the goal in 50 iterations
    precond_pose_error: tuple[float, float] = (0.1, 1.0)
    tol: float = 1e-7  # stop a seed when its relative cost decrease stays below this
    patience: int = 5  # ... for this many iterations


@dataclass(frozen=True)
class OptimizeResult:
    """Per seed: ``q (B, T, 7)``, ``dt (B,)`` from :func:`datagen.planning.timing.choose_dt`, final
    ``position_error (B,)`` m and ``rotation_error (B,)`` rad of the last waypoint, ``cost (B,)``
    total, ``collision (B,)`` the collision part, ``iterations (B,)`` steps taken; ``finite (B,)``
    False where the seed's own cost or gradient was non-finite. A step to a non-finite cost is never
    taken, so ``q`` is always finite."""

    q: np.ndarray
    dt: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray
    cost: np.ndarray
    collision: np.ndarray
    iterations: np.ndarray
    finite: np.ndarray


def _tau(T: int) -> np.ndarray:
    """``(T,)`` linear progress 0 → 1 between the pinned end blocks."""
    return np.clip((np.arange(T) - (PIN - 1)) / (T - 2 * PIN + 1), 0.0, 1.0)


def seed_profile(T: int = T_WAYPOINTS) -> np.ndarray:
    """``(T,)`` progress 0 → 1 along a seed: 0 on the start block, 1 on the goal block, a quintic
    (minimum-jerk) ramp between, so seeds start and end at rest."""
    tau = _tau(T)
    return smoothstep(tau)


def linear_seeds(start_q: np.ndarray, goal_qs: np.ndarray, T: int = T_WAYPOINTS) -> np.ndarray:
    """Straight joint-space lines ``start (7,)`` -> each of ``goal_qs (G, 7)`` -> ``(G, T, 7)``, timed by
    :func:`seed_profile`."""
    start_q = check_q(start_q)
    goal_qs = check_q(goal_qs, batch=True)
    if start_q.shape != (7,):
        raise ValueError(f"expected start_q of shape (7,), got {start_q.shape}")
    return start_q + seed_profile(T)[None, :, None] * (goal_qs - start_q)[:, None, :]


def jitter(seeds: np.ndarray, n: int, rng: np.random.Generator, scale: float = 0.3) -> np.ndarray:
    """``n`` perturbed copies of ``seeds (S, T, 7)`` (taken in turn) -> ``(n, T, 7)``: smooth bumps
    (first two sine modes, ``scale`` rad std per joint) that vanish on the pinned end blocks."""
    seeds = np.asarray(seeds, dtype=np.float64)
    if seeds.ndim != 3 or seeds.shape[2] != 7 or len(seeds) == 0:
        raise ValueError(f"expected seeds of shape (S>=1, T, 7), got {seeds.shape}")
    T = seeds.shape[1]
    tau = _tau(T)
    modes = np.stack([np.sin(np.pi * tau), np.sin(2 * np.pi * tau)])  # (2, T)
    c = rng.normal(0.0, scale, (n, 2, 7))
    return seeds[np.arange(n) % len(seeds)] + np.einsum("mt,nmj->ntj", modes, c)


@functools.lru_cache(maxsize=16)
def _differences(T: int, n: int) -> np.ndarray:
    """``(T + 2·REST_PAD - n, T)``: the n-th unit-step backward differences of ``Q (T, 7)`` executed from
    rest to rest (:func:`~datagen.robot.derivatives.at_rest`). On a trajectory pinned ``PIN`` waypoints at
    each end the windows the padding adds are all zero: the cost is that of ``Q`` alone."""
    pad = np.concatenate([np.repeat(np.eye(T)[:1], REST_PAD, 0), np.eye(T), np.repeat(np.eye(T)[-1:], REST_PAD, 0)])
    return np.diff(pad, n=n, axis=0)


@functools.lru_cache(maxsize=16)
def _smoothness_hessian(T: int, w_acc: float, w_jerk: float) -> np.ndarray:
    """``H (T, T)`` with smoothness cost ½ Σ_j Q[:, j]ᵀ H Q[:, j] = w_acc Σ(Δ²q)² + w_jerk Σ(Δ³q)², rest to rest."""
    A, J = _differences(T, 2), _differences(T, 3)
    return 2.0 * (w_acc * A.T @ A + w_jerk * J.T @ J)


def _free(T: int, pin: int) -> np.ndarray:
    """``E (T, T - 2 pin + 1)``: Q = E x (+ the constant start block) for free variables ``x``."""
    E = np.zeros((T, T - 2 * pin + 1))
    E[pin:-pin, :-1] = np.eye(T - 2 * pin)
    E[-pin:, -1] = 1.0
    return E


@functools.lru_cache(maxsize=16)
def _preconditioner(T: int, w_acc: float, w_jerk: float, ridge: float, goal_curvature: float,
                    pin: int = PIN) -> np.ndarray:
    """``(T-2pin+1, T-2pin+1)``: inverse of the smoothness Hessian on the free waypoints, plus ``ridge`` × its
    mean diagonal and ``goal_curvature`` on the goal block (the pose cost's typical curvature). Jerk² alone
    has a condition number ~T⁶; this makes L-BFGS's initial metric right for the stiff parts."""
    E = _free(T, pin)
    K = E.T @ _smoothness_hessian(T, w_acc, w_jerk) @ E
    K += ridge * np.mean(np.diag(K)) * np.eye(len(K))
    K[-1, -1] += goal_curvature
    return np.linalg.inv(K)


@functools.lru_cache(maxsize=16)
def _difference_lists(T: int) -> tuple:
    """The unit-step velocity, acceleration and jerk operators of :func:`_differences` as the compiled
    cost takes them: ``(rows, columns, values, op_start, op_rows)``, operator k being entries
    ``op_start[k]:op_start[k + 1]`` of the nonzeros (they are banded), each at most ``op_rows`` rows."""
    nonzero = [np.nonzero(_differences(T, n)) for n in (1, 2, 3)]
    rows = np.concatenate([r for r, _ in nonzero]).astype(np.int64)
    cols = np.concatenate([c for _, c in nonzero]).astype(np.int64)
    vals = np.concatenate([_differences(T, n)[r, c] for n, (r, c) in zip((1, 2, 3), nonzero)]).astype(np.float64)
    op_start = np.cumsum([0] + [len(r) for r, _ in nonzero]).astype(np.int64)
    return rows, cols, vals, op_start, T + 2 * REST_PAD - 1


@numba.njit(cache=True)
def _smooth_cost(Q, seed, lo, hi, w_bounds, d_row, d_col, d_val, op_start, op_rows, smooth_w, caps, weights, cost,
                 G):
    """Fill ``cost (N,)`` and ``G (N, T, 7)`` with the smoothness cost, the joint position hinge and the
    derivative hinges of ``Q (N, T, 7)``, and their gradient. Difference operator k (entries
    ``op_start[k]:op_start[k + 1]`` of the (row, column, value) lists, at most ``op_rows`` rows) adds
    ``smooth_w[k] Σ(Dq)²`` and the hinge ``weights[k, b] · max(|Dq| − caps[k, b], 0)²`` per seed ``b = seed[n]``
    (``caps``, ``weights (K, B, 7)``). Numpy took ~15 calls on arrays of a few hundred numbers each."""
    N, T, J = Q.shape
    dq = np.empty((op_rows, J))
    for n in range(N):
        b = seed[n]
        c = 0.0
        for t in range(T):
            for j in range(J):
                q = Q[n, t, j]
                g = 0.0
                if q > hi[j]:
                    c += w_bounds * (q - hi[j]) ** 2
                    g = 2.0 * w_bounds * (q - hi[j])
                elif q < lo[j]:
                    c += w_bounds * (lo[j] - q) ** 2
                    g = -2.0 * w_bounds * (lo[j] - q)
                G[n, t, j] = g
        for o in range(op_start.shape[0] - 1):
            dq[:] = 0.0
            for e in range(op_start[o], op_start[o + 1]):
                r, k, v = d_row[e], d_col[e], d_val[e]
                for j in range(J):
                    dq[r, j] += v * Q[n, k, j]
            w = smooth_w[o]
            for r in range(op_rows):  # dq becomes the cost's gradient in the differences
                for j in range(J):
                    d = dq[r, j]
                    c += w * d * d
                    grad = 2.0 * w * d
                    a = abs(d) - caps[o, b, j]
                    if a > 0.0:
                        h = a if d > 0 else -a
                        c += weights[o, b, j] * h * h
                        grad += 2.0 * weights[o, b, j] * h
                    dq[r, j] = grad
            for e in range(op_start[o], op_start[o + 1]):
                r, k, v = d_row[e], d_col[e], d_val[e]
                for j in range(J):
                    G[n, k, j] += v * dq[r, j]
        cost[n] = c


@numba.njit(cache=True)
def _goal_term(frames, ee, joint_frame, moves, goal_p, goal_R, seed, w_p, w_r, eps_p, eps_r, cost, gx):
    """Add the goal pose cost of the last waypoints (frames ``(N, F, 4, 4)``) to ``cost (N,)`` and its gradient
    to ``gx[:, -1] (N, 7)``: ``w_p (√(|e_p|² + ε_p²) − ε_p) + w_r (√(3 − tr(R R_gᵀ) + ε_r²) − ε_r)`` towards
    ``goal_p (B, 3)``, ``goal_R (B, 3, 3)`` of each seed ``b = seed[n]``; the hand's geometric Jacobian from the
    frames (``z_k × (p − o_k)``, ``z_k`` for the joints that move it)."""
    last = gx.shape[1] - 1
    for n in range(frames.shape[0]):
        b = seed[n]
        T = frames[n, ee]
        ex, ey, ez = T[0, 3] - goal_p[b, 0], T[1, 3] - goal_p[b, 1], T[2, 3] - goal_p[b, 2]
        M = np.empty((3, 3))  # R R_gᵀ
        for i in range(3):
            for k in range(3):
                M[i, k] = T[i, 0] * goal_R[b, k, 0] + T[i, 1] * goal_R[b, k, 1] + T[i, 2] * goal_R[b, k, 2]
        wx, wy, wz = M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]
        sp = np.sqrt(ex * ex + ey * ey + ez * ez + eps_p * eps_p)
        sr = np.sqrt(max(3.0 - (M[0, 0] + M[1, 1] + M[2, 2]), 0.0) + eps_r * eps_r)
        cost[n] += w_p * (sp - eps_p) + w_r * (sr - eps_r)
        a, r = w_p / sp, 0.5 * w_r / sr
        for k in range(7):
            f = frames[n, joint_frame[k]]
            zx, zy, zz = f[0, 2] * moves[k], f[1, 2] * moves[k], f[2, 2] * moves[k]
            rx, ry, rz = T[0, 3] - f[0, 3], T[1, 3] - f[1, 3], T[2, 3] - f[2, 3]
            jx, jy, jz = zy * rz - zz * ry, zz * rx - zx * rz, zx * ry - zy * rx
            gx[n, last, k] += a * (jx * ex + jy * ey + jz * ez) + r * (zx * wx + zy * wy + zz * wz)


class Objective:
    """The optimizer's cost over free variables ``x (N, T-2pin+1, 7)`` of seeds with problem data per seed.

    ``start_q (P, 7)``, ``goal_pose (P, 7)``, ``checkers`` P planning checkers (unused when
    ``config.w_collision == 0``), ``problem (B,)`` each seed's problem, ``T`` waypoints, ``dt (B,)`` [s]
    the step each seed's velocity and acceleration hinges assume (default the longest, ``DT_BOUNDS[1]``),
    ``pin`` waypoints held at the start and at the goal at each end (free variables ``(N, T-2pin+1, 7)``).
    """

    def __init__(self, robot: Robot, start_q: np.ndarray, goal_pose: np.ndarray, checkers: Sequence[PlanningChecker],
                 problem: np.ndarray, config: OptimizerConfig, T: int, dt: np.ndarray | None = None,
                 pin: int = PIN):
        self.robot, self.config, self.T, self.pin = robot, config, T, pin
        self.start = start_q[problem]  # (B, 7)
        self.goal_pose = goal_pose[problem]
        self.goal_p = self.goal_pose[:, :3]
        self.goal_R = quat_to_matrix(self.goal_pose[:, 3:])
        self.checkers, self.problem = checkers, problem
        lim = robot.limits
        m = config.bound_margin * (lim.upper - lim.lower)
        self.lo, self.hi = lim.lower + m, lim.upper - m
        dt = np.full(len(problem), DT_BOUNDS[1]) if dt is None else np.asarray(dt, dtype=np.float64)
        f, dt = config.velocity_fraction, dt[:, None]
        # per unit-step difference operator (velocity, acceleration, jerk): its smoothness weight (cost
        # w Σ(Dq)², so ½ QᵀHQ with H = _smoothness_hessian), its hinge's cap (B, 7) and weight (B, 7). The
        # jerk hinge's weight makes a violation by a fraction of its cap cost what the same fraction of the
        # velocity cap costs (its cap is ~dt² smaller); without a jerk cap its hinge never engages.
        B = len(problem)
        v_cap = f * lim.velocity * dt
        a_cap = f * lim.acceleration * dt**2
        if config.jerk_cap is None:
            j_cap, j_weight = np.full((B, 7), np.inf), np.zeros((B, 7))
        else:
            j_cap = np.full(7, config.jerk_cap) * dt**3
            j_weight = (v_cap / j_cap) ** 2
        self._smooth_w = np.array([0.0, config.w_acceleration, config.w_jerk])
        self._caps = np.ascontiguousarray(np.stack([v_cap, a_cap, j_cap]))
        self._weights = config.w_velocity * np.ascontiguousarray(np.stack([np.ones((B, 7)), np.ones((B, 7)), j_weight]))
        # the pose cost's curvature ≈ w / error |J|², with |J| ~ 0.5 m/rad for the position
        e_p, e_r = config.precond_pose_error
        self.precond = _preconditioner(T, config.w_acceleration, config.w_jerk, config.precond_ridge,
                                       config.w_position / e_p * 0.25 + config.w_rotation / e_r, pin)

    def expand(self, x: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """Free variables ``x (N, T-2pin+1, 7)`` of seeds ``seed (N,)`` -> trajectories ``(N, T, 7)``."""
        return np.concatenate([np.repeat(self.start[seed][:, None], self.pin, 1), x[:, :-1],
                               np.repeat(x[:, -1:], self.pin, 1)], axis=1)

    def reduce(self, G: np.ndarray) -> np.ndarray:
        """Gradient w.r.t. ``Q (N, T, 7)`` -> w.r.t. the free variables ``(N, T-2pin+1, 7)``."""
        return np.concatenate([G[:, self.pin:-self.pin], G[:, -self.pin:].sum(1, keepdims=True)], axis=1)

    def cost(self, x: np.ndarray, seed: np.ndarray):
        """Total cost ``(N,)``, its gradient ``(N, T-2pin+1, 7)`` and the collision part ``(N,)``."""
        c = self.config
        Q = np.ascontiguousarray(self.expand(x, seed))
        # smoothness, the joint position hinge (the pinned start is constant, its gradient is dropped by
        # reduce) and the velocity, acceleration (and jerk) hinges at each seed's dt, compiled
        cost, G = np.empty(len(Q)), np.empty_like(Q)
        _smooth_cost(Q, np.asarray(seed, np.int64), self.lo, self.hi, float(c.w_bounds), *_difference_lists(self.T),
                     self._smooth_w, self._caps, self._weights, cost, G)
        # collision (world + self), per checker group
        coll = np.zeros(len(x))
        if c.w_collision > 0:
            prob = self.problem[seed]
            for k in np.unique(prob):
                sel = prob == k
                cc, cg = self.checkers[k].trajectory_cost(Q[sel], activation=c.activation, swept=c.swept)
                coll[sel] = c.w_collision * cc
                G[sel] += c.w_collision * cg
        cost = cost + coll
        gx = self.reduce(G)
        # goal pose of the last waypoint, compiled (pseudo-Huber shaping: the pull towards the goal stays ~w
        # even at small errors, so collision costs near a goal set close to obstacles cannot hold the pose
        # millimetres away)
        frames = self.robot.fk(x[:, -1])
        _goal_term(frames, *self.robot.hand_chain, self.goal_p, self.goal_R,
                   np.asarray(seed, np.int64), c.w_position, c.w_rotation, c.position_eps, c.rotation_eps, cost, gx)
        return cost, gx, coll


def optimize(seeds: np.ndarray, start_q: np.ndarray, goal_pose: np.ndarray,
             checker: PlanningChecker | Sequence[PlanningChecker],
             config: OptimizerConfig = OptimizerConfig(), problem: np.ndarray | None = None,
             robot: Robot | None = None, until: Callable[[OptimizeResult], bool] | None = None,
             check_every: int = 25, dt: np.ndarray | None = None, pin: int = PIN) -> OptimizeResult:
    """Optimise ``seeds (B, T, 7)`` towards their problems.

    One problem: ``start_q (7,)``, ``goal_pose (7,)`` (xyz + wxyz of ``panda_hand``), ``checker`` a
    ``PlanningChecker``. Several: ``start_q (P, 7)``, ``goal_pose (P, 7)``, ``checker`` a sequence of P
    checkers and ``problem (B,)`` the problem index of each seed. A seed's start block is overwritten
    by its start; the rest is the initial guess. ``until(result) -> bool`` is asked every
    ``check_every`` iterations whether the current result suffices (it stops the run early, keeping
    one L-BFGS state throughout). ``dt (B,)`` [s] is the step at which each seed's velocity and
    acceleration must stay within ``config.velocity_fraction`` of the limits (default the longest step,
    ``DT_BOUNDS[1]``: the limits only bound the time; a shorter step asks for a faster trajectory).
    ``pin`` waypoints stay at the start (and at the goal) at each end: with ``PIN`` the trajectory holds
    still there itself, with fewer it leaves rest from its first waypoint (the costs and ``dt`` take
    it executed from rest to rest either way). Returns :class:`OptimizeResult`.
    """
    robot = robot or default_robot()
    seeds = np.asarray(seeds, dtype=np.float64)
    if not 1 <= pin <= PIN:
        raise ValueError(f"pin must lie in [1, {PIN}], got {pin}")
    if seeds.ndim != 3 or seeds.shape[2] != 7 or seeds.shape[1] < 2 * pin + 1 or len(seeds) == 0:
        raise ValueError(f"expected seeds of shape (B>=1, T>={2 * pin + 1}, 7), got {seeds.shape}")
    if not np.all(np.isfinite(seeds)):
        raise ValueError("seeds contain NaN or inf")
    B, T, _ = seeds.shape
    single = np.asarray(start_q).ndim == 1
    start_q = check_q(np.atleast_2d(start_q), batch=True)
    goal_pose = np.atleast_2d(np.asarray(goal_pose, dtype=np.float64))
    P = len(start_q)
    if goal_pose.shape != (P, 7) or not np.all(np.isfinite(goal_pose)):
        raise ValueError(f"expected finite goal poses of shape {'(7,)' if single else (P, 7)}, "
                         f"got {np.shape(goal_pose)}")
    checkers = [checker] if single else list(checker)
    if single and problem is None:
        problem = np.zeros(B, dtype=int)
    if problem is None or np.shape(problem) != (B,) or len(checkers) != P:
        raise ValueError(f"with {P} problems pass {P} checkers and problem indices of shape ({B},)")
    problem = np.asarray(problem, dtype=int)
    if problem.min() < 0 or problem.max() >= P:
        raise ValueError(f"problem indices must lie in [0, {P}), got [{problem.min()}, {problem.max()}]")
    if dt is not None and (np.shape(dt) != (B,) or not np.all(np.asarray(dt) > 0)):
        raise ValueError(f"expected positive time steps of shape ({B},), got {np.shape(dt)}")
    return _lbfgs(Objective(robot, start_q, goal_pose, checkers, problem, config, T, dt, pin),
                  np.concatenate([seeds[:, pin:-pin], seeds[:, -1:]], axis=1), config, until, check_every)


def _project(P: Objective, x: np.ndarray) -> np.ndarray:
    lim = P.robot.limits
    return np.clip(x, lim.lower, lim.upper)


def _result(P: Objective, x, f, coll, iters, finite) -> OptimizeResult:
    everyone = np.arange(len(x))
    q = P.expand(x, everyone)
    position, rotation = pose_error(P.robot.ee_pose(x[:, -1]), P.goal_pose)
    return OptimizeResult(q=q, dt=choose_dt(q, P.robot.limits), position_error=position,
                          rotation_error=rotation, cost=f.copy(), collision=coll.copy(), iterations=iters.copy(),
                          finite=finite)


def _lbfgs(P: Objective, x: np.ndarray, c: OptimizerConfig, until, check_every: int) -> OptimizeResult:
    B, n = len(x), x[0].size
    x = _project(P, x)
    everyone = np.arange(B)
    f, g, coll = P.cost(x, everyone)
    finite = np.isfinite(f) & np.all(np.isfinite(g), axis=(1, 2))
    S = np.zeros((B, c.history, n))
    Y = np.zeros((B, c.history, n))
    rho = np.zeros((B, c.history))
    head = np.zeros(B, dtype=int)  # next slot of the circular history
    stall = np.zeros(B, dtype=int)
    trust = np.ones(B)  # step multiplier: shrinks when no scale decreases the cost
    iters = np.zeros(B, dtype=int)
    scales = np.asarray(c.line_search, dtype=np.float64)
    active = finite.copy()
    for it in range(c.iterations):
        if until is not None and it > 0 and it % check_every == 0 and until(_result(P, x, f, coll, iters, finite)):
            break
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        gi = g[idx].reshape(len(idx), n)
        d = -_two_loop(gi, S[idx], Y[idx], rho[idx], head[idx], P.precond, x.shape[1:])
        d *= trust[idx, None] * np.minimum(1.0, c.max_step / np.maximum(np.abs(d).max(1, keepdims=True), 1e-300))
        # all step scales of all active seeds in one batched evaluation
        cand = x[idx][:, None] + scales[None, :, None, None] * d.reshape(len(idx), 1, *x.shape[1:])
        cand = _project(P, cand.reshape(-1, *x.shape[1:]))
        seed = np.repeat(idx, len(scales))
        fc, gc, cc = P.cost(cand, seed)
        ok = np.isfinite(fc) & np.all(np.isfinite(gc), axis=(1, 2))
        fc = np.where(ok, fc, np.inf).reshape(len(idx), len(scales))
        best = np.argmin(fc, axis=1)
        flat = np.arange(len(idx)) * len(scales) + best
        fb = fc[np.arange(len(idx)), best]
        improved = fb < f[idx]
        moved, stay = idx[improved], idx[~improved]
        xn, gn = cand[flat[improved]], gc[flat[improved]]
        s_ = (xn - x[moved]).reshape(len(moved), n)
        y_ = (gn - g[moved]).reshape(len(moved), n)
        sy = np.einsum("bi,bi->b", s_, y_)
        good = sy > 1e-10 * np.linalg.norm(s_, axis=1) * np.linalg.norm(y_, axis=1)
        gm, slot = moved[good], head[moved[good]]
        S[gm, slot], Y[gm, slot], rho[gm, slot] = s_[good], y_[good], 1.0 / sy[good]
        head[gm] = (slot + 1) % c.history
        rel = (f[moved] - fb[improved]) / np.maximum(np.abs(f[moved]), 1e-12)
        stall[moved] = np.where(rel < c.tol, stall[moved] + 1, 0)
        x[moved], g[moved], f[moved], coll[moved] = xn, gn, fb[improved], cc[flat[improved]]
        iters[idx] += 1
        trust[moved] = np.minimum(1.0, 4.0 * trust[moved])
        # no scale decreased the cost: shorter steps and a fresh curvature history
        stall[stay] += 1
        trust[stay] *= 0.1
        S[stay], Y[stay], rho[stay] = 0.0, 0.0, 0.0
        active &= stall < c.patience
    return _result(P, x, f, coll, iters, finite)


def _two_loop(g: np.ndarray, S: np.ndarray, Y: np.ndarray, rho: np.ndarray, head: np.ndarray,
              H0: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Batched L-BFGS two-loop recursion: ``H g`` for ``g (B, n)`` with histories ``S, Y (B, m, n)``,
    ``rho (B, m)`` (0 = empty slot), ``head (B,)`` the next slot (newest = head - 1) and the initial
    metric ``H0 (K, K)`` acting on the time axis of ``shape = (K, 7)``, scaled by sᵀy / yᵀH0y; with no
    history the preconditioned gradient, its largest component 1 (the caller scales it by max_step)."""
    out = np.empty_like(g)
    _two_loop_kernel(np.ascontiguousarray(g), np.ascontiguousarray(S), np.ascontiguousarray(Y),
                     np.ascontiguousarray(rho), np.asarray(head, np.int64), np.ascontiguousarray(H0), shape[1], out)
    return out


@numba.njit(cache=True)
def _two_loop_kernel(g, S, Y, rho, head, H0, width, out):
    """:func:`_two_loop` seed by seed into ``out (B, n)``; compiled, as numpy spent its time in per-call
    overhead on these few hundred numbers per seed."""
    B, m, n = S.shape
    K = H0.shape[0]
    q, r, tmp, alpha = np.empty(n), np.empty(n), np.empty(n), np.empty(m)

    def h0(v, res):  # H0 on the time axis of v (K, width), flattened
        res[:] = (H0 @ np.ascontiguousarray(v).reshape(K, width)).ravel()

    for b in range(B):
        q[:] = g[b]
        for i in range(m):  # newest first
            s = (head[b] - 1 - i) % m
            a = rho[b, s] * np.dot(S[b, s], q)
            alpha[i] = a
            q -= a * Y[b, s]
        h0(q, r)
        newest = (head[b] - 1) % m
        if rho[b, newest] > 0:
            h0(Y[b, newest], tmp)
            gamma = 1.0 / max(rho[b, newest] * np.dot(Y[b, newest], tmp), 1e-300)
        else:
            gamma = 1.0 / max(np.abs(r).max(), 1e-300)
        r *= gamma
        for i in range(m - 1, -1, -1):
            s = (head[b] - 1 - i) % m
            beta = rho[b, s] * np.dot(Y[b, s], r)
            r += (alpha[i] - beta) * S[b, s]
        out[b] = r
