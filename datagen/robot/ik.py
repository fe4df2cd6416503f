"""Numerical inverse kinematics of the end-effector: Levenberg–Marquardt from many starts at once.

All starts of all poses iterate together as one batch (one FK and one Jacobian per iteration), so
the cost per pose shrinks with the batch. A start that converges is frozen and, if it is far enough
from the solutions already kept for its pose and passes the optional ``valid`` filter, kept; a pose
stops once it has ``max_solutions``. Joint limits hold by clamping every step. Half of all random
starts never converge (stuck against a limit), and those that do mostly take under 15 iterations
(measured), so a start still running after ``RESTART_AFTER`` iterations is replaced by a fresh
random one: a pose keeps ``n_starts`` starts in flight until it is done or ``max_iters`` is spent.

The damping follows Sugihara (2011): ``lambda = |e|^2 / 2 + 1e-6``, large far from the goal (a
gradient step) and vanishing near it (a Gauss–Newton step), so no line search is needed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numba
import numpy as np

from datagen.robot.model import Robot, check_q
from datagen.robot.transforms import pose_to_matrix

if TYPE_CHECKING:
    from datagen.collision.planning import PlanningChecker

POS_TOL = 1e-4  # m
ROT_TOL = np.radians(0.05)  # rad
MAX_STEP = 0.5  # rad: the largest joint change of one iteration, against overshoot far from the goal
RESTART_AFTER = 20  # iterations
GOAL_IK_ROUNDS = 4  # rounds of fresh starts before a goal is declared without a valid IK solution
GOAL_REFUSED = "no valid goal IK"  # how no_goal_reason begins where the pose has IK solutions, none valid


def solve_ik(robot: Robot, pose: np.ndarray, rng: np.random.Generator, n_starts: int = 32,
             max_solutions: int = 8, valid: Callable[[np.ndarray], np.ndarray] | None = None,
             seeds: np.ndarray | None = None, **kw) -> np.ndarray:
    """Distinct IK solutions of one end-effector pose.

    ``pose (7,)`` xyz + wxyz of ``panda_hand`` in the base frame; ``seeds (K, 7)`` optional first
    starts (at most ``n_starts``, clipped to the limits; the rest uniform in them); ``valid`` a
    filter ``(N, 7) -> (N,) bool`` (e.g. collision-free). Returns ``(S, 7)``,
    ``0 <= S <= max_solutions``, within the joint limits, each within ``pos_tol`` [m] and
    ``rot_tol`` [rad] of the pose, pairwise at least ``min_distance`` apart (max abs joint
    difference). Keyword options as :func:`solve_ik_batch`.
    """
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (7,):
        raise ValueError(f"expected one pose of shape (7,) = xyz + wxyz, got {pose.shape}")
    if seeds is not None:
        seeds = np.asarray(seeds, dtype=np.float64)
        if seeds.ndim != 2 or seeds.shape[1] != 7:
            raise ValueError(f"expected seeds of shape (K, 7), got {seeds.shape}")
        seeds = seeds[None]
    return solve_ik_batch(robot, pose[None], rng, n_starts, max_solutions, valid, seeds, **kw)[0]


def goal_solutions(robot: Robot, goal_pose: np.ndarray, checker: PlanningChecker, rng: np.random.Generator,
                   n_starts: int = 32, max_solutions: int = 8, rounds: int = GOAL_IK_ROUNDS) -> np.ndarray:
    """IK solutions of ``goal_pose (7,)`` (xyz [m] + wxyz of ``panda_hand``) that ``checker`` finds
    collision-free -> ``(S, 7)`` [rad], ``S <= max_solutions``; options as :func:`solve_ik`. While none is
    found, up to ``rounds`` rounds of ``n_starts`` fresh starts: a hand deep in a drawer or a box has few
    collision-free solutions among many."""
    found = np.zeros((0, 7))
    for _ in range(rounds):
        found = solve_ik(robot, goal_pose, rng, n_starts=n_starts, max_solutions=max_solutions,
                         valid=checker.config_valid)
        if len(found):
            break
    return found


def no_goal_reason(robot: Robot, goal_pose: np.ndarray, checker: PlanningChecker, rng: np.random.Generator,
                   n_starts: int = 32) -> str:
    """Why :func:`goal_solutions` found nothing for ``goal_pose (7,)``: how many IK solutions the pose has
    (from ``n_starts`` fresh starts) and why the planning model rejects the first of them."""
    found = solve_ik(robot, goal_pose, rng, n_starts=n_starts)
    if len(found) == 0:
        return f"no IK solution for the goal pose ({n_starts} starts)"
    return f"{GOAL_REFUSED} ({len(found)} solutions, 0 valid; the first is {checker.explain(found[0])})"


def solve_ik_batch(robot: Robot, poses: np.ndarray, rng: np.random.Generator, n_starts: int = 32,
                   max_solutions: int = 8, valid: Callable[[np.ndarray], np.ndarray] | None = None,
                   seeds: np.ndarray | None = None, pos_tol: float = POS_TOL, rot_tol: float = ROT_TOL,
                   max_iters: int = 100, min_distance: float = 0.05) -> list[np.ndarray]:
    """IK of many poses at once: ``poses (P, 7)``, ``seeds (P, K, 7)`` optional -> list of ``(S_i, 7)``.

    Options as :func:`solve_ik`; ``max_iters`` bounds the iterations of every start.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise ValueError(f"expected poses of shape (P, 7) = xyz + wxyz, got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses contain NaN or inf")
    if np.any(np.abs(np.linalg.norm(poses[:, 3:], axis=1) - 1) > 1e-3):
        raise ValueError("pose quaternions (wxyz) must have unit norm")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if n_starts < 1 or max_solutions < 1:
        raise ValueError(f"n_starts and max_solutions must be positive, got {n_starts}, {max_solutions}")
    P, lim = len(poses), robot.limits
    starts = rng.uniform(lim.lower, lim.upper, (P, n_starts, 7))
    if seeds is not None:
        seeds = check_q(seeds)
        if seeds.ndim != 3 or seeds.shape[0] != P:
            raise ValueError(f"expected seeds of shape (P={P}, K, 7), got {seeds.shape}")
        k = min(seeds.shape[1], n_starts)
        starts[:, :k] = np.clip(seeds[:, :k], lim.lower, lim.upper)
    target = pose_to_matrix(poses)
    q = starts.reshape(-1, 7)
    owner = np.repeat(np.arange(P), n_starts)  # pose index of every start
    age = np.zeros(len(q), int)  # iterations of every start
    kept: list[list[np.ndarray]] = [[] for _ in range(P)]
    for _ in range(max_iters):
        if len(q) == 0:
            break
        frames = robot.fk(q)
        e = error_twist(frames[:, robot.ee_index], target[owner])
        done = (np.linalg.norm(e[:, :3], axis=1) <= pos_tol) & (np.linalg.norm(e[:, 3:], axis=1) <= rot_tol)
        if done.any():
            _keep(kept, q[done], owner[done], valid, max_solutions, min_distance)
        full = np.array([len(k) >= max_solutions for k in kept])
        active = ~done & ~full[owner]
        q, owner, e, frames, age = q[active], owner[active], e[active], frames[active], age[active]
        if len(q) == 0:
            break
        q = _lm_steps(q, frames, e, robot.hand_chain, lim)
        age += 1
        stale = age >= RESTART_AFTER
        if stale.any():
            q[stale] = rng.uniform(lim.lower, lim.upper, (int(stale.sum()), 7))
            age[stale] = 0
    return [np.array(k).reshape(-1, 7) for k in kept]


def _lm_steps(q: np.ndarray, frames: np.ndarray, e: np.ndarray, chain: tuple, lim) -> np.ndarray:
    """One damped step of every start ``q (N, 7)`` (frames ``fk(q)``, error twists ``e (N, 6)``; ``chain`` is
    :attr:`Robot.hand_chain`), clamped to the joint limits: ``dq = Jᵀ (J Jᵀ + λ I)⁻¹ e``, its largest
    component at most ``MAX_STEP``."""
    out = np.empty_like(q)
    _lm_kernel(q, frames, e, *chain, lim.lower, lim.upper, MAX_STEP, out)
    return out


@numba.njit(cache=True)
def _lm_kernel(q, frames, e, ee, joint_frame, moves, lower, upper, max_step, out):
    """:func:`_lm_steps` start by start: the hand's geometric Jacobian from the frames (linear rows
    ``z_k × (p − o_k)``, angular ``z_k``), a Cholesky solve of the damped normal matrix, the step.
    Compiled: numpy spent its time in per-call overhead on 6 × 7 matrices."""
    J, L, y = np.empty((6, 7)), np.empty((6, 6)), np.empty(6)
    for n in range(q.shape[0]):
        p = frames[n, ee, :3, 3]
        for k in range(7):
            f = frames[n, joint_frame[k]]
            zx, zy, zz = f[0, 2] * moves[k], f[1, 2] * moves[k], f[2, 2] * moves[k]
            rx, ry, rz = p[0] - f[0, 3], p[1] - f[1, 3], p[2] - f[2, 3]
            J[0, k], J[1, k], J[2, k] = zy * rz - zz * ry, zz * rx - zx * rz, zx * ry - zy * rx
            J[3, k], J[4, k], J[5, k] = zx, zy, zz
        lam = 1e-6
        for i in range(6):
            lam += 0.5 * e[n, i] * e[n, i]
        for i in range(6):  # L Lᵀ = J Jᵀ + λ I, then L Lᵀ y = e
            for j in range(i + 1):
                a = lam if i == j else 0.0
                for k in range(7):
                    a += J[i, k] * J[j, k]
                for k in range(j):
                    a -= L[i, k] * L[j, k]
                L[i, j] = np.sqrt(a) if i == j else a / L[j, j]
        for i in range(6):
            a = e[n, i]
            for k in range(i):
                a -= L[i, k] * y[k]
            y[i] = a / L[i, i]
        for i in range(5, -1, -1):
            a = y[i]
            for k in range(i + 1, 6):
                a -= L[k, i] * y[k]
            y[i] = a / L[i, i]
        biggest = 1e-12
        for k in range(7):
            d = 0.0
            for i in range(6):
                d += J[i, k] * y[i]
            out[n, k] = d
            biggest = max(biggest, abs(d))
        scale = min(1.0, max_step / biggest)
        for k in range(7):
            out[n, k] = min(max(q[n, k] + scale * out[n, k], lower[k]), upper[k])


def error_twist(T: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Error twist from ``T (N, 4, 4)`` to ``target (N, 4, 4)``: ``(N, 6)`` = position difference [m]
    and rotation vector of ``R_target R^T`` [rad], both in the base frame. The residual each
    Levenberg–Marquardt step solves ``J dq = e`` for; its two norms equal
    :func:`datagen.robot.transforms.pose_error` up to rounding."""
    T, target = np.asarray(T, np.float64), np.asarray(target, np.float64)
    out = np.empty((len(T), 6))
    _twists(np.ascontiguousarray(T), np.ascontiguousarray(target), out)
    return out


@numba.njit(cache=True)
def _twists(T, target, out):
    """:func:`error_twist` pose by pose (compiled: it runs on every IK iteration's few starts)."""
    for n in range(T.shape[0]):
        R = np.empty((3, 3))
        for i in range(3):
            out[n, i] = target[n, i, 3] - T[n, i, 3]
            for j in range(3):
                R[i, j] = target[n, i, 0] * T[n, j, 0] + target[n, i, 1] * T[n, j, 1] + target[n, i, 2] * T[n, j, 2]
        wx, wy, wz = 0.5 * (R[2, 1] - R[1, 2]), 0.5 * (R[0, 2] - R[2, 0]), 0.5 * (R[1, 0] - R[0, 1])
        s = np.sqrt(wx * wx + wy * wy + wz * wz)  # sin(angle)
        angle = np.arctan2(s, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0))
        factor = angle / s if s > 1e-9 else 1.0
        out[n, 3], out[n, 4], out[n, 5] = wx * factor, wy * factor, wz * factor


def _keep(kept: list[list[np.ndarray]], q: np.ndarray, owner: np.ndarray, valid, max_solutions: int,
          min_distance: float) -> None:
    """Add converged ``q (N, 7)`` of poses ``owner (N,)`` to ``kept`` if new, valid and room is left."""
    def is_new(qi, sols):
        return all(np.abs(qi - s).max() >= min_distance for s in sols)

    fresh = np.array([is_new(qi, kept[o]) for qi, o in zip(q, owner)], bool)
    q, owner = q[fresh], owner[fresh]
    if valid is not None and len(q):
        ok = np.asarray(valid(q), bool)
        if ok.shape != (len(q),):
            raise ValueError(f"valid must return ({len(q)},) bool, got shape {ok.shape}")
        q, owner = q[ok], owner[ok]
    for qi, o in zip(q, owner):
        if len(kept[o]) < max_solutions and is_new(qi, kept[o]):
            kept[o].append(qi)
