"""Finite-difference derivatives of uniformly timed waypoints — one definition for the optimizer's
smoothness cost, the ground-truth limit check and the benchmark's jerk metric."""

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
