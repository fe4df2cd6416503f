"""Seed quality: how close are the seeder's samples to the expert trajectories, against straight-line seeds?

For each problem of a split (its first view), draws ``--n`` samples and measures the distance to the
expert trajectory: mean over waypoints of the joint-space L2 norm [rad]. Reports the mean over samples
and the best of the samples, beside the straight line from the start to the problem's IK goal (the
expert's own first seed) and, as an oracle, the straight line to the expert's own last waypoint, for all
problems, for those that needed the graph planner, and for those whose straight line collides with the
scene (ground truth, densely): the problems where a seed has to know the way round. It also reports the
pose error of the samples' last waypoints (best of the samples by position + rotation, median over
problems): what the optimizer must close when the planner solves no IK.

Run: .venv/bin/python scripts/seed_quality.py --dataset data/dataset.zarr --checkpoint models/diffusion.pt
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean over waypoints of ``|a - b|_2``: ``a (..., T, 7)``, ``b (T, 7)`` -> ``(...)`` [rad]."""
    return np.linalg.norm(a - b, axis=-1).mean(-1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--checkpoint", default="models/diffusion.pt")
    ap.add_argument("--split", default="val")
    ap.add_argument("--n", type=int, default=12, help="samples per problem")
    ap.add_argument("--steps", type=int, default=5, help="DDIM steps")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from datagen.collision.groundtruth import GroundTruthChecker
    from datagen.robot.transforms import pose_error
    from datagen.store.dataset import DatasetError, open_dataset
    from diffusion.checkpoint import CheckpointError
    from diffusion.seeder import Seeder

    try:
        ds = open_dataset(args.dataset)
        seeder = Seeder.load(args.checkpoint)
        problems = ds.problems_in_split(args.split)
    except (FileNotFoundError, DatasetError, CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    rows = []
    for j in problems:
        views = ds.views_of(int(j))
        if not views:
            continue
        p, traj = ds.problem(int(j)), ds.trajectory(int(j))
        s = seeder.sample(views[0], p.start_q, p.goal_pose, n=args.n, steps=args.steps,
                          rng=np.random.default_rng([args.seed, int(j)]))
        line = np.linspace(p.start_q, p.goal_q, len(traj.q))
        oracle = np.linspace(p.start_q, traj.q[-1], len(traj.q))
        d = distance(s, traj.q)
        collides = not GroundTruthChecker(ds.scene(p.scene), seeder.robot).check_trajectory(line).ok
        dp, dr = pose_error(seeder.robot.ee_pose(s[:, -1]), p.goal_pose)  # (n,) [m], (n,) [rad]
        b = np.argmin(dp / 0.005 + dr / np.radians(2.86))
        rows.append((traj.graph_planner, d.mean(), d.min(), distance(line, traj.q), distance(oracle, traj.q),
                     collides, dp[b], np.degrees(dr[b])))
    if not rows:
        print(f"error: no problems with views in split {args.split!r}", file=sys.stderr)
        return 1
    a = np.array(rows, dtype=float)
    out = {}
    for name, sel in (("all", np.ones(len(a), bool)), ("graph_planner", a[:, 0] > 0),
                      ("straight_line_collides", a[:, 5] > 0)):
        out[name] = {"problems": int(sel.sum())}
        if sel.any():
            out[name].update({
                "diffusion_mean_rad": float(a[sel, 1].mean()), "diffusion_best_rad": float(a[sel, 2].mean()),
                "straight_line_rad": float(a[sel, 3].mean()),
                "straight_line_to_expert_end_rad": float(a[sel, 4].mean()),
                "diffusion_mean_closer_share": float(np.mean(a[sel, 1] < a[sel, 3])),
                "sample_end_error_mm_median": float(np.median(a[sel, 6]) * 1000),
                "sample_end_error_deg_median": float(np.median(a[sel, 7]))})
    print(json.dumps({"split": args.split, "samples": args.n, "steps": args.steps, **out}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
