"""How right is the planning model near contact? False positives and misses against the ground truth.

Configurations that matter (inside the joint limits): the starts and goals of problem stores
(imported MπNet / MotionBenchMaker sets, or a generated dataset), the same jittered by up to
±0.08 rad per joint, and, for stores with expert trajectories, points along them (densified) that
the ground truth puts within 2 cm of contact; plus random configurations in an empty world for
self-collision. Truth is the ground-truth checker (FCL, link hulls against the exact primitives).
Each model is the planning checker's ``config_free``: the spheres alone, and the two tiers.

With ``--observation depth`` the planning checker sees what a depth-mode planner sees: the ESDF and the
error patches of the problem's view(s), chosen as ``seeder-bench run --views K`` chooses them, with the
space they occlude kept out of (``patches + occluded``, carved at the problem's start and goal as
:func:`benchmark.observation.planning_world` carves it) and without (``patches``); beside them, the same
views' ESDF alone (its spheres, then points on the link hulls against it: the depth tier before the
patches). A miss is
then *seen* when FCL's contact points lie on a surface one of those views saw (the observed depth at a
contact's pixel within ``SEEN_TOL`` of the contact's own), else *unseen*: nothing the camera saw.

    .venv/bin/python scripts/planning_model_accuracy.py STORE.zarr [STORE.zarr ...] [--problems N]
        [--observation mesh|depth] [--views K] [--json F]

Prints one table row per (store, configuration set, model): false positives among ground-truth-free
configurations, and misses among those penetrating by ≥ 1 mm (in depth mode: seen / unseen).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from benchmark.observation import planning_world
from benchmark.protocol import Query
from benchmark.runner import choose_views
from datagen.collision.groundtruth import GroundTruthChecker, place
from datagen.collision.planning import PlanningChecker
from datagen.planning.expert import densify
from datagen.robot.model import default_robot
from datagen.store.dataset import open_dataset
from datagen.world.scene import Scene
from render.cameras import backproject
from render.esdf import ESDF

JITTER = 0.08  # rad, per joint
NEAR = 0.02  # m: "near contact"
MISS = 1e-3  # m: a miss is a configuration penetrating at least this deep that the model calls free
MODELS = {"spheres": False, "two-tier": True}
# depth mode: the views' ESDF alone (spheres; spheres then hull points, the tier before the patches), the
# two tiers against the views' patches, and those keeping out of occluded space too (the planners' default)
DEPTH_MODELS = ("ESDF spheres", "ESDF hull points", "patches", "patches + occluded")
SEEN_TOL = 0.01  # m


def truth(gt: GroundTruthChecker, q: np.ndarray) -> np.ndarray:
    """Signed distance [m] of the ground truth at each of ``q (N, 7)`` (negative: penetration)."""
    return np.array([gt.signed_distance(x) for x in q])


def contact_points(gt: GroundTruthChecker, q: np.ndarray) -> np.ndarray:
    """``(C, 3)`` FCL contact positions [m] of the link–obstacle pairs in contact at ``q (7,)``."""
    import fcl

    frame = gt.robot.fk(q)
    geom = gt.geometry
    objs = [place(o, frame[link]) for o, link in zip(gt.link_objects, geom.links)]
    req = fcl.CollisionRequest(num_max_contacts=32, enable_contact=True)
    out = []
    for s in geom.world_slots:
        for ob in gt.obstacles:
            res = fcl.CollisionResult()
            if fcl.collide(objs[s], ob, req, res):
                out += [np.asarray(c.pos, float) for c in res.contacts]
    return np.array(out).reshape(-1, 3)


def seen(views, points: np.ndarray) -> bool:
    """Whether any of ``points (C, 3)`` lies on a surface one of ``views`` saw."""
    from render.cameras import project

    for v in views:
        H, W = v.depth.shape
        uv, z = project(v.K, v.T_base_cam, points)
        pix = np.rint(np.where(z[:, None] > 0, uv, -1)).astype(int)
        inside = (z > 0) & (pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)
        observed = v.depth[pix[inside, 1], pix[inside, 0]]
        if np.any((observed > 0) & (np.abs(observed - z[inside]) <= SEEN_TOL)):
            return True
    return False


def tally(rows: list, store: str, name: str, world, q: np.ndarray, d: np.ndarray, gt=None, views=None) -> None:
    """Add a row per model; configurations outside the joint limits are left out (a collision model's
    business is collisions: ``config_free``). With ``views`` (depth mode), misses are split by whether
    their contact lies on a surface the views saw."""
    within = default_robot().limits.within(q)
    q, d = q[within], d[within]
    free, deep = d > 0, d <= -MISS
    if views is None:
        models = {m: PlanningChecker(world, precise=p) for m, p in MODELS.items()}
    else:
        voxels = ESDF.from_points(np.concatenate([backproject(v.depth, v.K, v.T_base_cam) for v in views]))
        checkers = (PlanningChecker(voxels, precise=False), PlanningChecker(voxels), *map(PlanningChecker, world))
        models = dict(zip(DEPTH_MODELS, checkers))
    for model, checker in models.items():
        valid = checker.config_free(q)
        row = {"store": store, "set": name, "model": model, "n": int(len(q)), "free": int(free.sum()),
               "false_positive": int((free & ~valid).sum()), "penetrating_1mm": int(deep.sum()),
               "missed": int((deep & valid).sum()), "missed_seen": 0}
        if views is not None:
            row["missed_seen"] = sum(seen(views, contact_points(gt, x)) for x in q[deep & valid])
        rows.append(row)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stores", nargs="+")
    ap.add_argument("--problems", type=int, default=400, help="at most this many problems per store")
    ap.add_argument("--self-samples", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--observation", choices=("mesh", "depth"), default="mesh")
    ap.add_argument("--views", type=int, default=1, help="views per problem in depth mode (as seeder-bench run)")
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    robot = default_robot()
    depth = args.observation == "depth"
    rows: list = []
    for path in args.stores:
        ds = open_dataset(path)
        imported = "problems/start_collides" in ds.root
        pick = np.sort(rng.permutation(ds.n_problems)[: args.problems])
        by_world: dict[int, list[int]] = {}
        for j in pick:  # one world per scene in mesh mode, per problem (its views) in depth mode
            by_world.setdefault(int(j) if depth else ds.problem(int(j)).scene, []).append(int(j))
        sets: dict[str, list] = {"starts and goals": [], "jittered": [], "along expert paths": []}
        for js in by_world.values():
            scene = ds.scene(ds.problem(js[0]).scene)
            gt = GroundTruthChecker(scene)
            world, views = scene, None
            if depth:
                views = ds.views_of(js[0])
                if not views:
                    continue
                views = [views[i] for i in choose_views(len(views), args.views, args.seed, js[0])]
                p = ds.problem(js[0])  # the planner's world: occluded space carved at its start and goal
                query = Query(problem=js[0], start_q=p.start_q, goal_pose=p.goal_pose, robot=robot, views=tuple(views))
                world = (ESDF.from_views(views, occlusion=False), planning_world(query)[0])
            ends = np.concatenate([[ds.problem(j).start_q, ds.problem(j).goal_q] for j in js])
            jit = np.repeat(ends, 4, 0) + rng.uniform(-JITTER, JITTER, (4 * len(ends), 7))
            jit = jit[robot.limits.within(jit)]
            sets["starts and goals"].append((world, ends, truth(gt, ends), gt, views))
            sets["jittered"].append((world, jit, truth(gt, jit), gt, views))
            if not imported:
                along = np.concatenate([densify(ds.trajectory(j).q.astype(np.float64), 0.05) for j in js])
                d = truth(gt, along)
                sets["along expert paths"].append((world, along[d < NEAR], d[d < NEAR], gt, views))
        for name, parts in sets.items():
            rows.extend(_merge(f"{path} ({args.observation})", name, parts))
    if not depth:
        empty = Scene.from_primitives("empty")
        q = rng.uniform(robot.limits.lower, robot.limits.upper, (args.self_samples, 7))
        tally(rows, "(empty world)", "random, self-collision", empty, q, truth(GroundTruthChecker(empty), q))
    print(f"{'store':40} {'set':24} {'model':16} {'n':>6} {'free':>6} {'false pos':>14} {'pen>=1mm':>8} "
          f"{'missed':>12} {'seen':>5}")
    for r in rows:
        fp = f"{r['false_positive']} ({100 * r['false_positive'] / max(r['free'], 1):.1f}%)"
        miss = f"{r['missed']} ({100 * r['missed'] / max(r['penetrating_1mm'], 1):.1f}%)"
        print(f"{r['store'][-40:]:40} {r['set']:24} {r['model']:16} {r['n']:6d} {r['free']:6d} {fp:>14} "
              f"{r['penetrating_1mm']:8d} {miss:>12} {r['missed_seen'] if depth else '':>5}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


def _merge(store: str, name: str, parts: list) -> list:
    """Tally per world, summed over worlds."""
    acc: dict[str, dict] = {}
    keys = ("n", "free", "false_positive", "penetrating_1mm", "missed", "missed_seen")
    for world, q, d, gt, views in parts:
        if len(q) == 0:
            continue
        part: list = []
        tally(part, store, name, world, q, d, gt, views)
        for r in part:
            a = acc.setdefault(r["model"], dict(r, **{k: 0 for k in keys}))
            for k in keys:
                a[k] += r[k]
    return list(acc.values())


if __name__ == "__main__":
    main()
