"""Make ``datagen/data/self_collision.json``: the link pairs the ground-truth checker tests for
self-collision, chosen by sampling as MoveIt's setup assistant does.

Every pair of collision links is classified over uniformly random configurations inside the joint
limits (a fixed seed, so reruns give the same file):
- adjacent: parent and child in the chain (through mesh-less frames) — they touch by construction;
- always: in collision in at least ALWAYS of the samples (a pair the arm cannot separate);
- never: in collision in none of the samples (a pair the limits keep apart);
the rest are checked. Run: ``.venv/bin/python scripts/self_collision_pairs.py [--samples N]``.
"""

from __future__ import annotations

import argparse
import itertools
import json

import numpy as np

from datagen.groundtruth import SELF_COLLISION_FILE, link_pairs_in_collision, robot_geometry
from datagen.robot import default_robot

SEED = 20241106
ALWAYS = 0.95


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000)
    args = ap.parse_args()
    c = classify(args.samples)
    doc = {
        "pairs": [p[:2] for p in c["checked"]],
        "rates": {f"{a}/{b}": r for a, b, r in c["checked"]},
        "excluded": {k: c[k] for k in ("adjacent", "always", "never")},
        "method": {"samples": args.samples, "seed": SEED, "always_fraction": ALWAYS,
                   "sampling": "uniform inside the URDF joint limits, fingers at 0.04 m, convex link meshes"},
    }
    with open(SELF_COLLISION_FILE, "w") as fh:
        json.dump(doc, fh, indent=1)
    print(f"{len(doc['pairs'])} pairs checked; excluded " +
          ", ".join(f"{len(v)} {k}" for k, v in doc["excluded"].items()) + f" -> {SELF_COLLISION_FILE}")


if __name__ == "__main__":
    main()
