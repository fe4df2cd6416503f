"""One thread per process for numpy's BLAS, numba and torch, where processes are the parallelism.

Dataset workers, benchmark workers and the perf suite's one-core figures run one process per core;
more threads per process only fight over the cores (torch with more threads ran ~10x slower on 2
shared cores: docs/diffusion.md). The variables are read when a library starts its thread pool,
so set them before numpy, numba or torch is imported; pools already started are resized.
"""

from __future__ import annotations

import os
import sys

THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")


def one_thread_env() -> dict[str, str]:
    """:data:`THREAD_VARS` set to ``"1"``, the environment of processes started elsewhere (dask workers)."""
    return dict.fromkeys(THREAD_VARS, "1")


def one_thread_per_process(override: bool = True) -> None:
    """Set :data:`THREAD_VARS` to 1 in this process and resize torch's and numba's pools to one thread
    if they are imported already. ``override=False`` (entry points, before those imports) only sets
    the variables that are unset, so a user's own setting wins."""
    for var, value in one_thread_env().items():
        if override:
            os.environ[var] = value
        else:
            os.environ.setdefault(var, value)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    if "numba" in sys.modules:
        sys.modules["numba"].set_num_threads(1)
