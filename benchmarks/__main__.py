"""Run the performance suite: ``python -m benchmarks [NAME ...]`` (all figures when no name)."""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import sys

# One core, as the targets are stated; must be set before numpy/numba/torch start their pools.
for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import benchmarks  # noqa: E402


def main(argv: list[str]) -> int:
    for mod in pkgutil.iter_modules(benchmarks.__path__):
        if mod.name.startswith("bench_"):
            importlib.import_module(f"benchmarks.{mod.name}")
    names = argv or list(benchmarks.REGISTRY)
    unknown = [n for n in names if n not in benchmarks.REGISTRY]
    if unknown:
        print(f"unknown benchmark(s): {', '.join(unknown)}; known: {', '.join(benchmarks.REGISTRY)}",
              file=sys.stderr)
        return 2
    for name in names:
        out = {"name": name, **benchmarks.REGISTRY[name]()}
        print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
