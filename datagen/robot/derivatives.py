"""Finite-difference derivatives of uniformly timed waypoints — one definition for the optimizer's
smoothness cost, the ground-truth limit check and the benchmark's jerk metric — and the rest states
a trajectory is executed between."""

from __future__ import annotations

import numpy as np


def finite_differences(q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Backward differences of ``q (..., T, 7)`` at step ``dt`` [s].

    Returns velocity ``(..., T-1, 7)``, acceleration ``(..., T-2, 7)`` and jerk ``(..., T-3, 7)``.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 2 or q.shape[-2] < 4:
        raise ValueError(f"expected waypoints of shape (..., T>=4, 7), got {q.shape}")
    if not dt > 0:
        raise ValueError(f"time step must be positive, got {dt}")
    v = np.diff(q, axis=-2) / dt
    a = np.diff(v, axis=-2) / dt
    j = np.diff(a, axis=-2) / dt
    return v, a, j


# Copies of the first and last waypoint that hold a trajectory at rest before and after it. The n-th
# backward difference spans n + 1 waypoints, so the first window that sees the motion leave rest is
# (q0, ..., q0, q1) with n copies of q0: n - 1 added. Jerk (n = 3) needs 2, which also covers
# acceleration (1) and velocity (0); more copies only add windows wholly at rest (all zero).
REST_PAD = 2


def at_rest(q: np.ndarray, pad: int = REST_PAD) -> np.ndarray:
    """``q (..., T, 7)`` held still ``pad`` steps before and after: the first and last waypoint repeated
    -> ``(..., T + 2 pad, 7)``, the trajectory as a robot executes it, from rest to rest."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([np.repeat(q[..., :1, :], pad, axis=-2), q, np.repeat(q[..., -1:, :], pad, axis=-2)],
                          axis=-2)
