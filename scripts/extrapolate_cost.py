"""What a dataset of the paper's size would cost, scaled from a measured store and its work folder.

Reads the store's ``cost`` attribute (core-seconds per stage, recorded by ``seeder-data run``/``pack``),
its counts and bytes on disk, and the work folder's bytes (batch files by stage), and scales each linearly
to ``--problems`` stored problems (default: the paper's 15 M). Linear scaling is the assumption to check:
run it on two stores of different sizes and compare the per-problem inputs it prints.

Run: .venv/bin/python scripts/extrapolate_cost.py --store data/dataset.zarr --work data/dataset.work
"""

from __future__ import annotations

import argparse
import os
import sys

PAPER_PROBLEMS = 15_000_000  # DiffusionSeeder trains on 15 M problems (and 12 M views)


def folder_bytes(path: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)


def batch_bytes(folder: str, n_batches: int) -> int:
    """Bytes of a stage folder's batch files ``batch_00000.npz`` .. of the store's scenes only: a work
    folder that a longer run extended holds more."""
    names = [f"batch_{b:05d}.npz" for b in range(n_batches)]
    return sum(os.path.getsize(os.path.join(folder, f)) for f in names if os.path.exists(os.path.join(folder, f)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True, help="a local store made by seeder-data run or pack")
    ap.add_argument("--work", help="its work folder (batch files), for the work-folder bytes")
    ap.add_argument("--problems", type=float, default=PAPER_PROBLEMS, help="stored problems to scale to")
    ap.add_argument("--workers", type=int, nargs="+", default=[64, 512], help="worker counts for pack hours")
    args = ap.parse_args()
    import zarr

    from pipelines.batches import STAGES

    try:
        attrs = zarr.open_group(args.store, mode="r").attrs.asdict()
    except Exception as e:  # zarr raises several types for a missing or foreign store
        print(f"error: {args.store} is not a readable store ({type(e).__name__}: {e})", file=sys.stderr)
        return 1
    cost, counts = attrs.get("cost"), attrs.get("counts", {})
    if not cost or not counts.get("problems"):
        print(f"error: {args.store} has no recorded cost (pack it with seeder-data pack)", file=sys.stderr)
        return 1
    n = counts["problems"]
    scale = args.problems / n
    print(f"measured: {n} problems, {counts['views']} views, {counts['scenes']} scenes ({args.store})")
    print(f"\n| quantity | per stored problem | at {args.problems:,.0f} problems |")
    print("|---|---|---|")
    for stage, s in cost["cpu_seconds"].items():
        print(f"| {stage} core-hours | {s / n:.4f} core-s | {s * scale / 3600:,.0f} |")
    total = cost["total_cpu_seconds"]
    print(f"| **total core-hours** | {total / n:.4f} core-s | **{total * scale / 3600:,.0f}** |")
    store = folder_bytes(args.store)
    print(f"| store | {store / n / 1e3:.2f} kB | {store * scale / 1e12:.2f} TB |")
    if args.work:
        batches = -(-counts["scenes"] // attrs["config"]["scenes"]["batch_size"])
        w = 0
        for stage in STAGES:
            b = batch_bytes(os.path.join(args.work, stage), batches)
            w += b
            print(f"| work folder: {stage} batches | {b / n / 1e3:.2f} kB | {b * scale / 1e12:.2f} TB |")
        print(f"| work folder, all batches | {w / n / 1e3:.2f} kB | {w * scale / 1e12:.2f} TB |")
    pack = cost["cpu_seconds"].get("pack", 0.0)
    for k in args.workers:
        print(f"| pack hours on {k} workers (if it scales linearly) | | {pack * scale / k / 3600:.2f} |")
    print(f"| views | {counts['views'] / n:.3f} per problem | {counts['views'] * scale / 1e6:.1f} M |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
