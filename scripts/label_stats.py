"""The expert's labels of one or more dataset stores side by side: duration, max jerk (executed from rest
to rest), joint path length, minimum clearance to the world (ground truth, at the waypoints), the share
seeded by BIT*, and a ground-truth re-check of every trajectory at its own dt.

    .venv/bin/python scripts/label_stats.py before.zarr after.zarr
    .venv/bin/python scripts/label_stats.py data/dataset.zarr --limit 500    # the first 500 problems

Changes that can alter labels are judged by these distributions on stores built from the same seed.
"""

from __future__ import annotations

import argparse

import numpy as np

from datagen.collision.groundtruth import GroundTruthChecker
from datagen.robot.derivatives import at_rest, finite_differences
from datagen.store.dataset import open_dataset


def labels(path: str, limit: int) -> dict[str, np.ndarray]:
    """Per stored problem of ``path`` (the first ``limit``; 0: all): duration [s], max_jerk [rad/s³],
    path_rad, clearance_mm (min signed distance over the waypoints), graph (bool), gt_ok (bool)."""
    ds = open_dataset(path)
    n = ds.n_problems if limit <= 0 else min(limit, ds.n_problems)
    out: dict[str, list] = {k: [] for k in ("duration", "max_jerk", "path_rad", "clearance_mm", "graph", "gt_ok")}
    checkers: dict[int, GroundTruthChecker] = {}
    for j in range(n):
        traj, s = ds.trajectory(j), int(ds.problem(j).scene)
        gt = checkers.get(s) or checkers.setdefault(s, GroundTruthChecker(ds.scene(s)))
        out["duration"].append((len(traj.q) - 1) * traj.dt)
        out["max_jerk"].append(np.abs(finite_differences(at_rest(traj.q), traj.dt)[2]).max())
        out["path_rad"].append(np.linalg.norm(np.diff(traj.q, axis=0), axis=1).sum())
        out["clearance_mm"].append(1000 * min(gt.signed_distance(q) for q in traj.q))
        out["graph"].append(bool(traj.graph_planner))
        out["gt_ok"].append(gt.check_trajectory(traj.q, traj.dt, rest_to_rest=True).ok)
    return {k: np.asarray(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stores", nargs="+", help="dataset stores (.zarr)")
    ap.add_argument("--limit", type=int, default=0, help="the first N problems of each store (0: all)")
    args = ap.parse_args()
    rows = {path: labels(path, args.limit) for path in args.stores}
    print(f"{'store':32s} {'n':>5s} {'graph':>6s} {'gt ok':>6s}   " + "   ".join(
        f"{k + ' mean / p50 / p98':>28s}" for k in ("duration s", "max_jerk", "path rad", "clearance mm")))
    for path, r in rows.items():
        cells = [f"{np.mean(r[k]):8.3g} / {np.median(r[k]):7.3g} / {np.percentile(r[k], 98):7.3g}"
                 for k in ("duration", "max_jerk", "path_rad", "clearance_mm")]
        print(f"{path[-32:]:32s} {len(r['duration']):5d} {r['graph'].sum():6d} {r['gt_ok'].sum():6d}   "
              + "   ".join(f"{c:>28s}" for c in cells))


if __name__ == "__main__":
    main()
