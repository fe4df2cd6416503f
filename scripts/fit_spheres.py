"""Make ``datagen/data/spheres.json``: the planning checker's sphere model of the Panda.

Deterministic (fixed seed) and re-runnable: ``.venv/bin/python scripts/fit_spheres.py``.

1. Coverage. The ground-truth checker treats every link as the solid convex hull of its collision
   mesh, so that solid is what the spheres must contain. A ball is convex, so a triangle lies inside
   it exactly when its three corners do: each hull is subdivided into triangles with edges of at most
   ``MAX_EDGE``, a grid of interior points (spacing ``INTERIOR``) stands for the inside, and every
   such element is assigned to one sphere that contains all of its corners. The surface is thus
   covered exactly (not only at samples), and ``MARGIN`` is added to each radius for rounding.
2. Fit. Per link, ``COUNTS`` spheres. False positives come from how far a sphere bulges out of the
   solid, bounded by ``r + sdf_hull(c)``. k-means of interior points gives the start; Lloyd-style
   rounds assign each element to the sphere that would bulge least to hold it and move every centre
   to minimise its bulge (a convex function; Nelder–Mead); finally a shrink pass hands elements that
   another sphere already contains over to it. Fingers are fixed open, but keep their own spheres on
   their own frames.
3. Self-collision pairs. Candidate sphere pairs are those between the link pairs the ground truth
   checks (``datagen/data/self_collision.json``). Inflated spheres touch where the meshes do not, so
   over ``SELF_SAMPLES`` random configurations (plus the nominal poses) a pair is dropped when (a) it
   comes closer than ``NOMINAL_CLEARANCE`` at ``NEUTRAL_Q`` or ``RETRACT_Q`` (so they are valid with
   room for the optimizer's activation distance), or (b) greedily, most false alarms first, when every
   sampled mesh collision of its link pair it detects is still detected by ``DETECTORS`` kept pairs.
   Inflated spheres of links 5 and 7 overlap in a third of all configurations while their
   meshes touch in 6 %, so without (b) a third of the arm's poses would be reported in collision;
   (b) makes self-collision conservative on samples rather than by construction.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from datagen.robot.model import NEUTRAL_Q, RETRACT_Q, default_robot
from datagen.robot.spheres import SPHERES_FILE, SphereModel, sphere_centers

SEED = 20241214
MAX_EDGE = 0.008  # m, longest edge of the covering triangles
INTERIOR = 0.01  # m, spacing of the interior grid
MARGIN = 0.0005  # m added to every radius
LLOYD_ROUNDS = 25
SELF_SAMPLES = 100000
# A dropped pair must leave every sampled mesh collision it saw with this many detectors: one was
# not enough on held-out samples (29 misses in 50 000), three gave none.
DETECTORS = 3
COUNTS = {
    "panda_link0": 3, "panda_link1": 5, "panda_link2": 5, "panda_link3": 5, "panda_link4": 5,
    "panda_link5": 12, "panda_link6": 6, "panda_link7": 8, "panda_hand": 12,
    "panda_leftfinger": 2, "panda_rightfinger": 2,
}
NOMINAL = (NEUTRAL_Q, RETRACT_Q)
NOMINAL_CLEARANCE = 0.01  # m: sphere pairs closer than this at a nominal pose are dropped


def covering_elements(hull, rng: np.random.Generator) -> np.ndarray:
    """Triangles ``(E, 3, 3)`` whose union contains the convex solid ``hull`` (a trimesh).

    Surface triangles of edge <= MAX_EDGE, plus interior grid points as degenerate triangles.
    """
    import trimesh

    V, F = trimesh.remesh.subdivide_to_size(hull.vertices, hull.faces, max_edge=MAX_EDGE)
    lo, hi = hull.bounds
    offset = rng.uniform(0, INTERIOR, 3)  # grid phase; fixed by the seed
    axes = [np.arange(a + o, b, INTERIOR) for a, b, o in zip(lo, hi, offset)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    inside = grid[hull.contains(grid)]
    return np.concatenate([V[F], np.repeat(inside[:, None], 3, axis=1)])


def snug_center(P: np.ndarray, planes: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Centre ``(3,)`` of the ball around points ``P (n, 3)`` that bulges least out of the convex
    solid with face ``planes (f, 4)`` (unit normal, offset): it minimises the convex bound
    ``max |p - c| + sdf(c)`` of that bulge (Nelder–Mead from ``start``). The radius is taken
    afterwards as the true farthest distance, so an inexact centre costs size, never coverage."""
    from scipy.optimize import minimize
    from scipy.spatial import ConvexHull, QhullError

    try:
        P = P[ConvexHull(P).vertices]
    except (QhullError, ValueError):  # flat or tiny sets: use them all
        pass

    def bulge(c):
        return np.sqrt(((P - c) ** 2).sum(1)).max() + (planes[:, :3] @ c - planes[:, 3]).max()

    res = minimize(bulge, start, method="Nelder-Mead", options={"xatol": 1e-5, "fatol": 1e-6, "maxiter": 600})
    return res.x if res.fun < bulge(start) else start


def reach(elements: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Farthest-corner distance ``(E, k)`` of each element ``(E, 3, 3)`` from each centre ``(k, 3)``."""
    return np.sqrt(((elements[:, :, None, :] - centers[None, None]) ** 2).sum(-1)).max(1)


def hull_planes(hull) -> np.ndarray:
    """Face planes ``(f, 4)`` of a convex trimesh: outward unit normal and offset (n . x = offset)."""
    n = np.asarray(hull.face_normals)
    return np.concatenate([n, np.einsum("fk,fk->f", n, hull.triangles[:, 0])[:, None]], 1)


def fit_link(elements: np.ndarray, k: int, rng: np.random.Generator, planes: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """``k`` spheres containing every element ``(E, 3, 3)`` of the convex solid with face ``planes``
    and bulging little out of it: centres ``(k, 3)``, radii ``(k,)``."""
    from scipy.cluster.vq import kmeans2

    def sdf(C):
        return (C @ planes[:, :3].T - planes[:, 3]).max(1)

    solid = elements[np.all(elements[:, 0] == elements[:, 2], axis=1), 0]
    C, _ = kmeans2(solid if len(solid) >= k else elements[:, 0], k, seed=rng, minit="++")
    for _ in range(LLOYD_ROUNDS):  # each element goes to the sphere that bulges least to hold it
        a = np.argmin(reach(elements, C) + sdf(C), 1)
        for i in range(k):
            if np.any(a == i):
                C[i] = snug_center(elements[a == i].reshape(-1, 3), planes, C[i])
    d = reach(elements, C)
    a = np.argmin(d + sdf(C), 1)
    R = np.array([d[a == i, i].max() if np.any(a == i) else 0.0 for i in range(k)])
    for _ in range(3):  # shrink: worst bulge first, give away what others already contain
        for i in np.argsort(-(R + sdf(C))):
            mine = a == i
            covered = d <= R[None, :]
            covered[:, i] = False
            other = mine & covered.any(1)
            a[other] = np.argmax(covered[other], 1)
            own = mine & ~other
            if not own.any():
                R[i] = 0.0
                continue
            C[i] = snug_center(elements[own].reshape(-1, 3), planes, C[i])
            d[:, i] = reach(elements, C[i][None])[:, 0]
            R[i] = d[own, i].max()
    keep = R > 0
    C, R = C[keep], R[keep]
    assert np.all((reach(elements, C) <= R[None] + 1e-12).any(1)), "coverage lost"
    return C, R


def fit_spheres(robot, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sphere frames ``(M,)``, centres ``(M, 3)`` in their link frame and radii ``(M,)``."""
    links, centers, radii = [], [], []
    for idx, mesh in robot.collision_meshes.items():
        name = robot.names[idx]
        hull = mesh.convex_hull
        C, R = fit_link(covering_elements(hull, rng), COUNTS[name], rng, hull_planes(hull))
        links += [idx] * len(C)
        centers.append(C)
        radii.append(R + MARGIN)
        bulge = R + (C @ hull_planes(hull)[:, :3].T - hull_planes(hull)[:, 3]).max(1) + MARGIN
        print(f"{name:18s} {len(C):2d} spheres, radii {R.min():.3f}-{R.max():.3f} m, "
              f"bulge out of the hull <= {bulge.max():.3f} m")
    return np.array(links), np.concatenate(centers), np.concatenate(radii)


def prune_self_pairs(robot, model: SphereModel, link_pairs: list[list[str]], rng: np.random.Generator,
                     samples: int) -> tuple[np.ndarray, dict]:
    """Sphere pairs ``(P, 2)`` kept for self-collision and a summary of the pruning (see module doc)."""
    from datagen.collision.groundtruth import link_pairs_in_collision, robot_geometry

    geom = robot_geometry(robot)
    slot = {n: k for k, n in enumerate(geom.names)}
    lp = np.array([[slot[a], slot[b]] for a, b in link_pairs])
    q = np.concatenate([np.array(NOMINAL), rng.uniform(robot.limits.lower, robot.limits.upper, (samples, 7))])
    mesh_hit = np.concatenate([link_pairs_in_collision(q[s:s + 5000], lp, robot)
                               for s in range(0, len(q), 5000)])  # (N, L)
    if mesh_hit[: len(NOMINAL)].any():
        raise RuntimeError("a nominal pose is in mesh self-collision")
    c = sphere_centers(robot, model, q)
    kept, dropped_nominal, dropped_greedy = [], 0, 0
    for li, (a, b) in enumerate(lp):
        ia = np.flatnonzero(model.link == geom.links[a])
        ib = np.flatnonzero(model.link == geom.links[b])
        pa, pb = np.repeat(ia, len(ib)), np.tile(ib, len(ia))
        gap = np.linalg.norm(c[:, pa] - c[:, pb], axis=-1) - model.radius[pa] - model.radius[pb]  # (N, S)
        X = gap < 0
        alive = ~np.any(gap[: len(NOMINAL)] < NOMINAL_CLEARANCE, axis=0)
        dropped_nominal += int((~alive).sum())
        hits = X[mesh_hit[:, li]] & alive  # sampled mesh collisions of this link pair
        detect = hits.sum(1)
        if np.any(detect == 0):
            raise RuntimeError(f"{link_pairs[li]}: a mesh collision is only seen by pairs touching at a nominal pose")
        false = (X & ~mesh_hit[:, li : li + 1]).sum(0)
        for s in np.argsort(-false, kind="stable"):
            if alive[s] and false[s] > 0 and np.all(detect[hits[:, s]] > DETECTORS):
                alive[s] = False
                detect -= hits[:, s]
                dropped_greedy += 1
        kept.append(np.stack([pa[alive], pb[alive]], 1))
    pairs = np.concatenate(kept)
    summary = {"samples": samples, "candidates": int(sum(
        np.sum(model.link == geom.links[a]) * np.sum(model.link == geom.links[b]) for a, b in lp)),
               "dropped_at_nominal_poses": dropped_nominal, "dropped_redundant": dropped_greedy,
               "kept": len(pairs)}
    return pairs, summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--self-samples", type=int, default=SELF_SAMPLES)
    ap.add_argument("--out", default=SPHERES_FILE)
    args = ap.parse_args()
    from datagen.collision.groundtruth import SELF_COLLISION_FILE

    robot = default_robot()
    rng = np.random.default_rng(np.random.SeedSequence(SEED))
    link, center, radius = fit_spheres(robot, rng)
    model = SphereModel(link, center, radius, np.zeros((0, 2), int))
    with open(SELF_COLLISION_FILE) as fh:
        link_pairs = json.load(fh)["pairs"]
    pairs, summary = prune_self_pairs(robot, model, link_pairs, rng, args.self_samples)
    print(f"{len(link)} spheres; self pairs: {summary}")
    out = {
        "frames": [robot.names[i] for i in link],
        "center": np.round(center, 6).tolist(),
        "radius": np.round(radius + 1e-6, 6).tolist(),  # rounding up keeps coverage
        "self_pairs": pairs.tolist(),
        "method": {"seed": SEED, "max_edge": MAX_EDGE, "interior": INTERIOR, "margin": MARGIN,
                   "counts": COUNTS, "self": summary, "urdf_sha256": robot.urdf_hash},
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    tmp = args.out + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(out, fh, indent=1)
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
