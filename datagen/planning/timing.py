"""Time steps for waypoint trajectories: the uniform dt that just meets the robot's limits, and a
toppra time-optimal retiming (velocity + acceleration) for paths that come without timing."""

from __future__ import annotations

import numpy as np

from datagen.robot.derivatives import finite_differences
from datagen.robot.model import Limits

DT_BOUNDS = (0.02, 0.15)  # s, cuRobo's clamp
# Relative slack so the limit check (same finite differences) passes despite rounding.
DT_SLACK = 1e-4


def required_dt(q: np.ndarray, limits: Limits) -> np.ndarray:
    """Smallest uniform dt [s] at which ``q (..., T, 7)`` meets velocity, acceleration and jerk limits.

    With unit-step differences v₁, a₁, j₁ the limits scale as 1/dt, 1/dt², 1/dt³, so
    dt = max(|v₁|/vmax, √(|a₁|/amax), ∛(|j₁|/jmax)) (cuRobo's formula, Sundaralingam et al. 2023, at
    dt₀ = 1). Returns ``(...)``.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 2 or q.shape[-1] != 7:
        raise ValueError(f"expected waypoints of shape (..., T, 7), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("waypoints contain NaN or inf")
    v, a, j = finite_differences(q, 1.0)
    rv = np.max(np.abs(v) / limits.velocity, axis=(-2, -1))
    ra = np.sqrt(np.max(np.abs(a) / limits.acceleration, axis=(-2, -1)))
    rj = np.cbrt(np.max(np.abs(j) / limits.jerk, axis=(-2, -1)))
    return np.maximum(np.maximum(rv, ra), rj)


def choose_dt(q: np.ndarray, limits: Limits, bounds: tuple[float, float] = DT_BOUNDS) -> np.ndarray:
    """The time step of ``q (..., T, 7)``: :func:`required_dt` plus a hair of slack, clamped to
    ``bounds`` -> ``(...)``. Above the upper bound the limits are *not* met; the ground-truth check
    rejects such trajectories (the optimizer's velocity-bound cost keeps them rare)."""
    return np.clip(required_dt(q, limits) * (1.0 + DT_SLACK), bounds[0], bounds[1])


def _toppra_trajectory(path: np.ndarray, limits: Limits):
    import toppra
    import toppra.algorithm
    import toppra.constraint

    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 7 or len(path) < 2:
        raise ValueError(f"expected a path of shape (K>=2, 7), got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise ValueError("path contains NaN or inf")
    # Chord-length parameter; repeated waypoints (pinned ends) would make it non-increasing.
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    keep = np.concatenate([[True], step > 1e-9])
    path, s = path[keep], np.concatenate([[0.0], np.cumsum(step[step > 1e-9])])
    if len(path) < 2:
        return None
    toppra.setup_logging("WARNING")
    spline = toppra.SplineInterpolator(s / s[-1], path)
    vel = toppra.constraint.JointVelocityConstraint(np.stack([-limits.velocity, limits.velocity], 1))
    acc = toppra.constraint.JointAccelerationConstraint(np.stack([-limits.acceleration, limits.acceleration], 1))
    algo = toppra.algorithm.TOPPRA([vel, acc], spline, parametrizer="ParametrizeConstAccel")
    traj = algo.compute_trajectory()
    if traj is None:
        raise RuntimeError("toppra found no feasible time parametrisation of the path")
    return traj


def toppra_duration(q: np.ndarray, limits: Limits) -> float:
    """Time-optimal duration [s] of the path through ``q (T, 7)`` under velocity and acceleration
    limits (toppra on a cubic spline through the waypoints; 0 for a path that does not move)."""
    traj = _toppra_trajectory(q, limits)
    return 0.0 if traj is None else float(traj.duration)


def retime(path: np.ndarray, limits: Limits, n: int = 32) -> tuple[np.ndarray, float]:
    """Time-optimal retiming of ``path (K, 7)`` sampled at ``n`` uniform times -> ``(q (n, 7), dt)``.

    toppra has no jerk constraint and holds its limits at grid points only, so dt is raised to
    :func:`required_dt` of the samples: the finite-difference limit check passes at that dt.
    """
    traj = _toppra_trajectory(path, limits)
    if traj is None:
        q = np.repeat(np.asarray(path, float)[:1], n, axis=0)
        return q, DT_BOUNDS[0]
    q = traj(np.linspace(0.0, traj.duration, n))
    q[0], q[-1] = path[0], path[-1]
    dt = max(traj.duration / (n - 1), float(required_dt(q, limits)) * (1.0 + DT_SLACK))
    return q, dt
