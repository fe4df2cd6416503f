"""How right is the planning model near contact? False positives and misses against the ground truth.

Configurations that matter (inside the joint limits): the starts and goals of problem stores
(imported MπNet / MotionBenchMaker sets, or a generated dataset), the same jittered by up to
±0.08 rad per joint, and, for stores with expert trajectories, points along them (densified) that
the ground truth puts within 2 cm of contact; plus random configurations in an empty world for
self-collision. Truth is the ground-truth checker (FCL, link hulls against the exact primitives).
Each model is the planning checker's ``config_free``: the spheres alone, and the two tiers.

    .venv/bin/python scripts/planning_model_accuracy.py STORE.zarr [STORE.zarr ...] [--problems N] [--json F]

Prints one table row per (store, configuration set, model): false positives among ground-truth-free
configurations, and misses among those penetrating by ≥ 1 mm.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from datagen.collision.groundtruth import GroundTruthChecker
from datagen.collision.planning import PlanningChecker
from datagen.planning.expert import densify
from datagen.robot.model import default_robot
from datagen.store.dataset import open_dataset
from datagen.world.scene import Scene

JITTER = 0.08  # rad, per joint
NEAR = 0.02  # m: "near contact"
MISS = 1e-3  # m: a miss is a configuration penetrating at least this deep that the model calls free
MODELS = {"spheres": False, "two-tier": True}


def truth(gt: GroundTruthChecker, q: np.ndarray) -> np.ndarray:
    """Signed distance [m] of the ground truth at each of ``q (N, 7)`` (negative: penetration)."""
    return np.array([gt.signed_distance(x) for x in q])


def tally(rows: list, store: str, name: str, world, q: np.ndarray, d: np.ndarray) -> None:
    """Add a row per model; configurations outside the joint limits are left out (a collision model's
    business is collisions: ``config_free``)."""
    within = default_robot().limits.within(q)
    q, d = q[within], d[within]
    free, deep = d > 0, d <= -MISS
    for model, precise in MODELS.items():
        valid = PlanningChecker(world, precise=precise).config_free(q)
        rows.append({"store": store, "set": name, "model": model, "n": int(len(q)), "free": int(free.sum()),
                     "false_positive": int((free & ~valid).sum()), "penetrating_1mm": int(deep.sum()),
                     "missed": int((deep & valid).sum())})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--problems", type=int, default=400, help="at most this many problems per store")
    ap.add_argument("--self-samples", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    robot = default_robot()
    rows: list = []
    for path in args.stores:
        ds = open_dataset(path)
        imported = "problems/start_collides" in ds.root
        pick = np.sort(rng.permutation(ds.n_problems)[: args.problems])
        by_scene: dict[int, list[int]] = {}
        for j in pick:
            by_scene.setdefault(ds.problem(int(j)).scene, []).append(int(j))
        sets: dict[str, list] = {"starts and goals": [], "jittered": [], "along expert paths": []}
        for s, js in by_scene.items():
            scene = ds.scene(s)
            gt = GroundTruthChecker(scene)
            ends = np.concatenate([[ds.problem(j).start_q, ds.problem(j).goal_q] for j in js])
            jit = np.repeat(ends, 4, 0) + rng.uniform(-JITTER, JITTER, (4 * len(ends), 7))
            jit = jit[robot.limits.within(jit)]
            sets["starts and goals"].append((scene, ends, truth(gt, ends)))
            sets["jittered"].append((scene, jit, truth(gt, jit)))
            if not imported:
                along = np.concatenate([densify(ds.trajectory(j).q.astype(np.float64), 0.05) for j in js])
                d = truth(gt, along)
                sets["along expert paths"].append((scene, along[d < NEAR], d[d < NEAR]))
        for name, parts in sets.items():
            rows.extend(_merge(path, name, parts))
    empty = Scene.from_primitives("empty")
    q = rng.uniform(robot.limits.lower, robot.limits.upper, (args.self_samples, 7))
    tally(rows, "(empty world)", "random, self-collision", empty, q, truth(GroundTruthChecker(empty), q))
    print(f"{'store':34} {'set':24} {'model':9} {'n':>6} {'free':>6} {'false pos':>14} {'pen>=1mm':>8} {'missed':>12}")
    for r in rows:
        fp = f"{r['false_positive']} ({100 * r['false_positive'] / max(r['free'], 1):.1f}%)"
        miss = f"{r['missed']} ({100 * r['missed'] / max(r['penetrating_1mm'], 1):.1f}%)"
        print(f"{r['store'][-34:]:34} {r['set']:24} {r['model']:9} {r['n']:6d} {r['free']:6d} {fp:>14} "
              f"{r['penetrating_1mm']:8d} {miss:>12}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


def _merge(store: str, name: str, parts: list) -> list:
    """Tally per scene, summed over scenes."""
    acc: dict[str, dict] = {}
    for scene, q, d in parts:
        if len(q) == 0:
            continue
        part: list = []
        tally(part, store, name, scene, q, d)
        for r in part:
            a = acc.setdefault(r["model"], dict(r, n=0, free=0, false_positive=0, penetrating_1mm=0, missed=0))
            for k in ("n", "free", "false_positive", "penetrating_1mm", "missed"):
                a[k] += r[k]
    return list(acc.values())


if __name__ == "__main__":
    main()
