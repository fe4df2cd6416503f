"""Make ``datagen/data/self_collision.json``: the link pairs the ground-truth checker tests for
self-collision, chosen by sampling as MoveIt's setup assistant does.

Every pair of collision links is classified over uniformly random configurations inside the joint
limits (a fixed seed, so reruns give the same file):
- adjacent: parent and child in the chain (through mesh-less frames) — they touch by construction;
- always: in collision in at least ALWAYS of the samples (a pair the arm cannot separate);
- never: in collision in none of the samples (a pair the limits keep apart);
the rest are checked. Run: ``.venv/bin/python scripts/self_collision_pairs.py [--samples N]``.

For checked pairs two joints apart (link5 against link7, the hand and the fingers) it also tabulates
a lower bound of their clearance as a function of the first of the two joints, minimised over the
second: most configurations hold these pairs 2–4 cm apart, closer than their bounding boxes can
tell, and the table lets the checker skip FCL for them (``clearance_tables``).
"""

from __future__ import annotations

import argparse
import itertools
import json

import fcl
import numpy as np

from datagen.collision.groundtruth import SELF_COLLISION_FILE, link_pairs_in_collision, place, robot_geometry
from datagen.robot.model import default_robot

SEED = 20241106
ALWAYS = 0.95
TABLE_STEP = 0.005  # rad, grid of the tabulated joint
INNER_STEP = 0.02  # rad, grid of the joint minimised over


def adjacent(robot, a: int, b: int) -> bool:
    """True if frames ``a`` and ``b`` are parent and child, skipping frames without a mesh."""

    def mesh_parent(i):
        p = robot.frames[i].parent
        while p >= 0 and robot.frames[p].mesh is None:
            p = robot.frames[p].parent
        return p

    return mesh_parent(a) == b or mesh_parent(b) == a


def classify(samples: int, batch: int = 5000) -> dict:
    robot = default_robot()
    geom = robot_geometry(robot)
    pairs = np.array(list(itertools.combinations(range(len(geom.links)), 2)))
    rng = np.random.default_rng(np.random.SeedSequence(SEED))
    hits = np.zeros(len(pairs), int)
    for start in range(0, samples, batch):
        q = rng.uniform(robot.limits.lower, robot.limits.upper, (min(batch, samples - start), 7))
        hits += link_pairs_in_collision(q, pairs, robot).sum(0)
    out = {"checked": [], "adjacent": [], "always": [], "never": []}
    for (a, b), h in zip(pairs, hits):
        names = [geom.names[a], geom.names[b]]
        if adjacent(robot, int(geom.links[a]), int(geom.links[b])):
            out["adjacent"].append(names)
        elif h >= ALWAYS * samples:
            out["always"].append(names)
        elif h == 0:
            out["never"].append(names)
        else:
            out["checked"].append(names + [round(float(h) / samples, 6)])
    return out


def clearance_table(a: int, b: int) -> dict | None:
    """Clearance bound of link slots ``a``, ``b`` over the first of the two joints between them, or
    None if they are not two joints apart. Entry i bounds the clearance from below for that joint at
    ``start + i * step`` and any value of the second joint (grid minimum less the second joint's
    lever arm times half its grid step)."""
    robot = default_robot()
    geom = robot_geometry(robot)
    la, lb = int(geom.links[a]), int(geom.links[b])
    between = np.flatnonzero(robot.moved_by[lb] & ~robot.moved_by[la])
    if len(between) != 2 or (robot.moved_by[la] & ~robot.moved_by[lb]).any():
        return None  # the pair's relative pose depends on other than two joints
    j, k = between
    lim = robot.limits
    grid_j = np.arange(lim.lower[j], lim.upper[j] + TABLE_STEP, TABLE_STEP)
    grid_k = np.arange(lim.lower[k], lim.upper[k] + INNER_STEP, INNER_STEP)
    req = fcl.DistanceRequest(enable_signed_distance=True)
    objs = geom.objects()
    closest = np.empty(len(grid_j))
    for i, qj in enumerate(grid_j):
        q = np.zeros((len(grid_k), 7))
        q[:, j], q[:, k] = qj, grid_k
        closest[i] = min(fcl.distance(place(objs[a], f[la]), place(objs[b], f[lb]), req, fcl.DistanceResult())
                         for f in robot.fk(q))
    bound = closest - geom.lever[k, b] * INNER_STEP / 2
    return {"joint": int(j), "start": float(grid_j[0]), "step": TABLE_STEP,
            "clearance": np.floor(bound * 1e5).astype(int).tolist(), "unit": 1e-5}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000)
    args = ap.parse_args()
    c = classify(args.samples)
    slot = {n: k for k, n in enumerate(robot_geometry().names)}
    tables = {}
    for a, b, _ in c["checked"]:
        table = clearance_table(slot[a], slot[b])
        if table is not None:
            tables[f"{a}/{b}"] = table
    doc = {
        "pairs": [p[:2] for p in c["checked"]],
        "clearance_tables": tables,
        "rates": {f"{a}/{b}": r for a, b, r in c["checked"]},
        "excluded": {k: c[k] for k in ("adjacent", "always", "never")},
        "method": {"samples": args.samples, "seed": SEED, "always_fraction": ALWAYS,
                   "sampling": "uniform inside the URDF joint limits, convex link meshes",
                   "urdf_sha256": default_robot().urdf_hash, "finger_width": default_robot().finger_width},
    }
    with open(SELF_COLLISION_FILE, "w") as fh:
        json.dump(doc, fh, indent=1)
    print(f"{len(doc['pairs'])} pairs checked; excluded " +
          ", ".join(f"{len(v)} {k}" for k, v in doc["excluded"].items()) + f" -> {SELF_COLLISION_FILE}")


if __name__ == "__main__":
    main()
