"""Ground-truth checker figures: dense trajectory checks and batches of configurations."""

import time

import numpy as np

from datagen.collision.groundtruth import GroundTruthChecker, place
from datagen.robot.model import default_robot
from datagen.scenes import make_scene
from datagen.world.types import T_WAYPOINTS
from perf import bench, median_time


def free_trajectories(gt: GroundTruthChecker, rng: np.random.Generator, k: int, near: float | None = None):
    """``k`` collision-free straight joint-space trajectories ``(32, 7)`` of up to 1 rad per joint;
    with ``near`` [m], only ones that pass within ``near`` of an obstacle or of the robot itself."""
    lim = default_robot().limits
    out = []
    while len(out) < k:
        a = rng.uniform(lim.lower, lim.upper, (64, 7))
        b = np.clip(a + rng.uniform(-1, 1, a.shape), lim.lower, lim.upper)
        for qa, qb in zip(a, b):
            traj = qa + np.linspace(0, 1, T_WAYPOINTS)[:, None] * (qb - qa)
            if len(out) == k or not gt.check_trajectory(traj).ok:
                continue
            if near is None or min(gt.signed_distance(q) for q in traj[::4]) < near:
                out.append(traj)
    return out


def fcl_manager_check(gt: GroundTruthChecker, q: np.ndarray, max_step: float) -> bool:
    """The plain way, for the baseline: uniform subdivision by the worst lever arm, and at every
    sample all links in an FCL dynamic-AABB-tree manager against the scene's, plus every self pair."""
    import fcl

    geom, robot = gt.geometry, gt.robot
    n = np.maximum(1, np.ceil(np.abs(np.diff(q, axis=0)) @ geom.lever.max(1) / max_step).astype(int))
    dense = np.concatenate([qa + np.linspace(0, 1, m, endpoint=False)[:, None] * (qb - qa)
                            for qa, qb, m in zip(q[:-1], q[1:], n)] + [q[-1:]])
    world = fcl.DynamicAABBTreeCollisionManager()
    world.registerObjects(gt.obstacles)
    world.setup()
    objs = geom.objects()
    links = fcl.DynamicAABBTreeCollisionManager()
    links.registerObjects(objs)
    links.setup()
    frames = robot.fk(dense)
    for f in frames:
        for o, link in zip(objs, geom.links):
            place(o, f[link])
        links.update()
        data = fcl.CollisionData(request=fcl.CollisionRequest())
        links.collide(world, data, fcl.defaultCollisionCallback)
        if data.result.is_collision:
            return False
        req = fcl.CollisionRequest()
        if any(fcl.collide(objs[a], objs[b], req, fcl.CollisionResult()) for a, b in gt.pairs):
            return False
    return True


@bench("gt_check_trajectory")
def gt_check_trajectory():
    """A collision-free 32-waypoint trajectory checked densely (5 mm), over cubby/tabletop/dresser:
    4 anywhere and 4 passing within 3 cm of something per scene (``near_*``)."""
    rng = np.random.default_rng(np.random.SeedSequence(7))
    cases, near = [], []
    for kind in ("cubby", "tabletop", "dresser"):
        gt = GroundTruthChecker(make_scene(kind, 0, 0, check_reach=False))
        cases += [(gt, t) for t in free_trajectories(gt, rng, 4)]
        near += [(gt, t) for t in free_trajectories(gt, rng, 4, near=0.03)]
    near_times = [median_time(lambda gt=gt, t=t: gt.check_trajectory(t), n=7)[0] for gt, t in near]
    times = [median_time(lambda gt=gt, t=t: gt.check_trajectory(t), n=7)[0] for gt, t in cases]
    cpu = [median_time(lambda gt=gt, t=t: gt.check_trajectory(t), n=7, clock=time.process_time)[0]
           for gt, t in cases]
    base = [median_time(lambda gt=gt, t=t: fcl_manager_check(gt, t, 0.005), n=3, warmup=1)[0]
            for gt, t in cases[::4]]
    assert all(fcl_manager_check(gt, t, 0.005) for gt, t in cases[::4])  # the baseline agrees
    med, med_base = float(np.median(times)), float(np.median(base))
    return {"median_s": med, "n": len(cases), "p90_s": float(np.percentile(times, 90)),
            "cpu_median_s": float(np.median(cpu)), "near_median_s": float(np.median(near_times)),
            "near_p90_s": float(np.percentile(near_times, 90)),
            "baseline": "fcl_manager_uniform_subdivision", "baseline_median_s": med_base,
            "ratio": med_base / med}


@bench("gt_config_free_1000")
def gt_config_free_1000():
    """1000 random configurations in a cubby scene (world + self collision)."""
    gt = GroundTruthChecker(make_scene("cubby", 0, 0, check_reach=False))
    lim = default_robot().limits
    q = np.random.default_rng(8).uniform(lim.lower, lim.upper, (1000, 7))
    med, _ = median_time(lambda: gt.config_free(q), n=9)
    cpu, _ = median_time(lambda: gt.config_free(q), n=9, clock=time.process_time)
    return {"median_s": med, "n": 9, "configs": 1000, "per_config_s": med / 1000, "cpu_median_s": cpu}
