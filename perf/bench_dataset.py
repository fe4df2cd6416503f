"""Dataset figures: loader throughput (target ≥ 2000 samples/s on one core) and sharded zarr writes."""

import os
import shutil
import tempfile

import numpy as np

from datagen.store.dataset import SCHEMA, VERSION, DatasetWriter, scene_split
from perf import bench, median_time

S, PER_SCENE, VIEWS_PER_SCENE, RES = 64, 12, 4, 256


def _columns(rng):
    """Realistic sizes: smooth depth images (a tilted plane with boxes), 32x7 trajectories."""
    P, V = S * PER_SCENE, S * VIEWS_PER_SCENE
    yy, xx = np.mgrid[0:RES, 0:RES]
    depth = np.empty((V, RES, RES), np.uint16)
    for v in range(V):
        d = 800 + 3 * yy + rng.integers(0, 400)
        x0, y0 = rng.integers(0, RES - 64, 2)
        d[y0:y0 + 64, x0:x0 + 64] -= 300
        depth[v] = d
    views = np.full((P, 4), -1, np.int32)
    views[:, :2] = np.repeat(np.arange(S), PER_SCENE)[:, None] * VIEWS_PER_SCENE + rng.integers(0, 4, (P, 2))
    z = lambda *shape: np.zeros(shape, np.float32)  # noqa: E731
    return {
        "scenes/kind": np.zeros(S, np.int8), "scenes/split": np.zeros(S, np.int8),
        "scenes/n_cuboids": np.full(S, 7, np.int32), "scenes/n_cylinders": np.zeros(S, np.int32),
        "scenes/cuboid_centers": z(S, 7, 3), "scenes/cuboid_dims": z(S, 7, 3), "scenes/cuboid_quats": z(S, 7, 4),
        "scenes/cylinder_centers": z(S, 1, 3), "scenes/cylinder_radii": z(S, 1), "scenes/cylinder_heights": z(S, 1),
        "scenes/cylinder_quats": z(S, 1, 4),
        "problems/scene": np.repeat(np.arange(S), PER_SCENE).astype(np.int32), "problems/origin": np.zeros(P, np.int8),
        "problems/start_q": rng.normal(size=(P, 7)), "problems/goal_pose": rng.normal(size=(P, 7)),
        "problems/goal_q": rng.normal(size=(P, 7)), "problems/goal_ik": rng.normal(size=(P, 4, 7)),
        "problems/n_goal_ik": np.full(P, 4, np.int32),
        "problems/trajectory": np.cumsum(rng.normal(0, 0.01, (P, 32, 7)), 1).astype(np.float32),
        "problems/dt": rng.uniform(0.02, 0.1, P), "problems/graph_planner": rng.random(P) < 0.2,
        "problems/solve_time": rng.random(P).astype(np.float32), "problems/iterations": np.zeros(P, np.int32),
        "problems/views": views,
        "views/scene": np.repeat(np.arange(S), VIEWS_PER_SCENE).astype(np.int32), "views/depth": depth,
        "views/K": np.tile(np.eye(3), (V, 1, 1)), "views/T_base_cam": np.tile(np.eye(4), (V, 1, 1)),
    }


def _write(path, cols):
    rows = {"scenes": S, "problems": S * PER_SCENE, "views": S * VIEWS_PER_SCENE}
    w = DatasetWriter(path, rows, {"K": 7, "C": 1, "G": 4, "M": 4, "H": RES, "W": RES},
                      {"schema": SCHEMA, "version": VERSION, "counts": rows}, overwrite=True)
    w.append(cols)
    w.close()


@bench("zarr_write")
def zarr_write():
    cols = _columns(np.random.default_rng(0))
    cols["scenes/split"] = scene_split(0, np.arange(S))
    raw = sum(a.nbytes for a in cols.values())
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "d.zarr")
        med, _ = median_time(lambda: _write(path, cols), n=5, warmup=1)
        size = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)
    return {"median_s": med, "n": 5, "raw_MB": raw / 1e6, "MB_per_s": raw / 1e6 / med,
            "compression": raw / size, "views": S * VIEWS_PER_SCENE, "problems": S * PER_SCENE}


@bench("loader_samples")
def loader_samples():
    from datagen.store.loader import ShardLoader

    cols = _columns(np.random.default_rng(0))
    tmp = tempfile.mkdtemp()
    try:
        path = os.path.join(tmp, "d.zarr")
        _write(path, cols)  # every scene in the train split
        loader = ShardLoader(path, "train", shuffle_buffer=512, rng=np.random.default_rng(0))
        n = len(loader)
        med, _ = median_time(lambda: sum(1 for _ in loader), n=3, warmup=1)
    finally:
        shutil.rmtree(tmp)
    return {"median_s": med, "n": 3, "samples": n, "samples_per_s": n / med, "target_per_s": 2000}
