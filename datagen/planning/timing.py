"""Time steps for waypoint trajectories: the uniform dt that just meets the robot's limits, a toppra
time-optimal retiming (velocity + acceleration) for paths that come without timing, and, where that
retiming's curve leaves a path that hugs an obstacle, one that stops at every vertex and so stays on it."""

from __future__ import annotations

import numpy as np

from datagen.robot.derivatives import at_rest, finite_differences
from datagen.robot.model import Limits

DT_BOUNDS = (0.02, 0.15)  # s, cuRobo's clamp
# Relative slack so the limit check (same finite differences) passes despite rounding.
DT_SLACK = 1e-4


def required_dt(q: np.ndarray, limits: Limits) -> np.ndarray:
    """Smallest uniform dt [s] at which ``q (..., T, 7)``, executed from rest to rest
    (:func:`~datagen.robot.derivatives.at_rest`, as the benchmark scores it), meets velocity,
    acceleration and jerk limits.

    With unit-step differences v₁, a₁, j₁ the limits scale as 1/dt, 1/dt², 1/dt³, so
    dt = max(|v₁|/vmax, √(|a₁|/amax), ∛(|j₁|/jmax)) (cuRobo's formula, Sundaralingam et al. 2023, at
    dt₀ = 1). A trajectory that holds still at both ends itself (the optimizer's pinned blocks) gets
    the same dt as without the rest states. Returns ``(...)``.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 2 or q.shape[-1] != 7:
        raise ValueError(f"expected waypoints of shape (..., T, 7), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("waypoints contain NaN or inf")
    v, a, j = finite_differences(at_rest(q), 1.0)
    rv = np.max(np.abs(v) / limits.velocity, axis=(-2, -1))
    ra = np.sqrt(np.max(np.abs(a) / limits.acceleration, axis=(-2, -1)))
    rj = np.cbrt(np.max(np.abs(j) / limits.jerk, axis=(-2, -1)))
    return np.maximum(np.maximum(rv, ra), rj)


def choose_dt(q: np.ndarray, limits: Limits, bounds: tuple[float, float] = DT_BOUNDS) -> np.ndarray:
    """The time step of ``q (..., T, 7)``: :func:`required_dt` plus a hair of slack, clamped to
    ``bounds`` -> ``(...)``. Above the upper bound the limits are *not* met; the ground-truth check
    rejects such trajectories (the optimizer's velocity-bound cost keeps them rare)."""
    return np.clip(required_dt(q, limits) * (1.0 + DT_SLACK), bounds[0], bounds[1])


def smoothstep(x: np.ndarray) -> np.ndarray:
    """The quintic (minimum-jerk) smoothstep ``(...)`` -> ``(...)``: 0 → 1 on [0, 1] with zero first and
    second derivatives at both ends."""
    return x**3 * (10 - 15 * x + 6 * x**2)


def plateau_profile(n: int, ramp: float) -> np.ndarray:
    """``(n,)`` progress 0 → 1 at ``n`` uniform times whose speed rises over the first ``ramp`` of the
    time along a quintic smoothstep, holds, and falls over the last ``ramp`` (0 < ramp ≤ 0.5): rest to
    rest with zero acceleration at the ends of the ramps, the peak speed 1 / (1 - ramp) of the mean
    (the minimum-jerk profile of the seeds peaks at 1.875)."""
    if not 0.0 < ramp <= 0.5:
        raise ValueError(f"ramp must lie in (0, 0.5], got {ramp}")
    tau = np.linspace(0.0, 1.0, 64 * n)
    x = np.clip(np.minimum(tau, 1.0 - tau) / ramp, 0.0, 1.0)
    speed = smoothstep(x)
    s = np.concatenate([[0.0], np.cumsum(speed[1:] + speed[:-1])])
    return np.interp(np.linspace(0.0, 1.0, n), tau, s / s[-1])


def plateau_resample(q: np.ndarray, limits: Limits, ramp: float) -> np.ndarray:
    """``q (T, 7)`` resampled along its own polyline at :func:`plateau_profile` times -> ``(T, 7)``, same
    ends. Progress is measured in time at full speed (max over joints of |Δq| / vmax), so the slowest
    joint sets the pace segment by segment: a first guess of a trajectory driven near its velocity
    limits, its corners left for an optimizer to round."""
    q = np.asarray(q, dtype=np.float64)
    step = np.max(np.abs(np.diff(q, axis=0)) / limits.velocity, axis=1)
    u = np.concatenate([[0.0], np.cumsum(step)])
    if u[-1] <= 0.0:
        return q.copy()
    target = plateau_profile(len(q), ramp) * u[-1]
    return np.stack([np.interp(target, u, q[:, j]) for j in range(q.shape[1])], axis=1)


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


def stop_at_vertices(path: np.ndarray, limits: Limits, n: int = 128) -> tuple[np.ndarray, float]:
    """``path (K, 7)`` traversed segment by segment from rest to rest (a quintic smoothstep along each
    straight joint-space segment) at about ``n`` uniform times -> ``(q (≥ K, 7), dt)``. Every waypoint lies on
    the path's polyline and every vertex is one, so a check of the straight segments between the waypoints
    checks the path itself (a smooth retiming cuts the corners); the price is a stop at each vertex.
    Samples per segment in proportion to its duration at full speed, at least 4."""
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 7 or len(path) < 2 or not np.all(np.isfinite(path)):
        raise ValueError(f"expected a finite path of shape (K>=2, 7), got {path.shape}")
    step = np.max(np.abs(np.diff(path, axis=0)) / limits.velocity, axis=1)
    share = step / max(step.sum(), 1e-12)
    parts = [path[:1]]
    for a, b, w in zip(path[:-1], path[1:], share):
        tau = np.linspace(0.0, 1.0, max(4, int(round(w * n))) + 1)[1:]
        parts.append(a + smoothstep(tau)[:, None] * (b - a))
    q = np.concatenate(parts)
    return q, float(choose_dt(q, limits))
