"""Performance suite. ``python -m perf [NAME ...]`` prints one JSON object per figure.

Each ``perf/bench_*.py`` registers functions with :func:`bench`; a function returns a dict
with at least ``median_s`` and ``n`` (and ``baseline`` / ``ratio`` where it measures against
something in the same run). Figures are medians of repeated runs on one core.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from datagen.runtime.threads import one_thread_per_process

# One core, as the figures are stated: set before numpy, numba or torch starts its pool. Here, not in
# __main__.py: `python -m perf` imports this package (and numpy, below) before it runs __main__.py.
one_thread_per_process(override=False)

import numpy as np  # noqa: E402

REGISTRY: dict[str, Callable[[], dict]] = {}


def bench(name: str):
    """Register a figure under ``name``."""

    def deco(fn):
        REGISTRY[name] = fn
        return fn

    return deco


def median_time(fn: Callable[[], object], n: int = 20, warmup: int = 2,
                clock: Callable[[], float] = time.perf_counter) -> tuple[float, np.ndarray]:
    """Median wall time [s] of ``fn()`` over ``n`` runs after ``warmup`` untimed ones; and all times.

    ``clock=time.process_time`` measures this process's CPU time instead (robust to a loaded machine).
    """
    for _ in range(warmup):
        fn()
    ts = np.empty(n)
    for i in range(n):
        t0 = clock()
        fn()
        ts[i] = clock() - t0
    return float(np.median(ts)), ts
