"""Run the performance suite: ``python -m perf [NAME ...]`` (all figures when no name)."""

from __future__ import annotations

import importlib
import json
import pkgutil
import sys

import perf  # sets one thread per process before anything imports numpy


def main(argv: list[str]) -> int:
    for mod in pkgutil.iter_modules(perf.__path__):
        if mod.name.startswith("bench_"):
            importlib.import_module(f"perf.{mod.name}")
    names = argv or list(perf.REGISTRY)
    unknown = [n for n in names if n not in perf.REGISTRY]
    if unknown:
        print(f"unknown benchmark(s): {', '.join(unknown)}; known: {', '.join(perf.REGISTRY)}",
              file=sys.stderr)
        return 2
    for name in names:
        out = {"name": name, **perf.REGISTRY[name]()}
        print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
