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
        J = robot.ee_jacobian(q, frames)
        lam = 0.5 * np.sum(e * e, axis=1) + 1e-6
        JJt = J @ np.swapaxes(J, 1, 2) + lam[:, None, None] * np.eye(6)
        dq = (np.swapaxes(J, 1, 2) @ np.linalg.solve(JJt, e[..., None]))[..., 0]
        scale = np.minimum(1.0, MAX_STEP / np.maximum(np.abs(dq).max(axis=1), 1e-12))
        q = np.clip(q + scale[:, None] * dq, lim.lower, lim.upper)
        age += 1
        stale = age >= RESTART_AFTER
        if stale.any():
            q[stale] = rng.uniform(lim.lower, lim.upper, (int(stale.sum()), 7))
            age[stale] = 0
    return [np.array(k).reshape(-1, 7) for k in kept]


def error_twist(T: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Error twist from ``T (N, 4, 4)`` to ``target (N, 4, 4)``: ``(N, 6)`` = position difference [m]
    and rotation vector of ``R_target R^T`` [rad], both in the base frame. The residual each
    Levenberg–Marquardt step solves ``J dq = e`` for; its two norms equal
    :func:`datagen.robot.transforms.pose_error` up to rounding."""
    dp = target[:, :3, 3] - T[:, :3, 3]
    R = target[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2)
    w = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.linalg.norm(w, axis=1)  # sin(angle)
    angle = np.arctan2(s, 0.5 * (np.trace(R, axis1=1, axis2=2) - 1))
    factor = np.where(s > 1e-9, angle / np.maximum(s, 1e-9), 1.0)
    return np.concatenate([dp, w * factor[:, None]], axis=1)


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
