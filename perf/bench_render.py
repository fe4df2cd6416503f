"""Depth rendering and ESDF figures: views/s at 256², ESDF build per view, ESDF lookups."""

import os
import time

# "On one core": llvmpipe (the EGL plugin's software GL on a CPU machine) reads this when it loads.
os.environ.setdefault("LP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from datagen.scenes import make_scene  # noqa: E402
from datagen.world.scene import KINDS  # noqa: E402
from datagen.world.types import View  # noqa: E402
from perf import bench, median_time  # noqa: E402
from render.cameras import sample_cameras  # noqa: E402
from render.depth import DepthRenderer  # noqa: E402


def _scenes_and_cameras():
    """One scene per family with its 12 cameras (seeded)."""
    out = []
    for i, kind in enumerate(KINDS):
        scene = make_scene(kind, 0, 0, check_reach=False)
        out.append((kind, scene, sample_cameras(scene, np.random.default_rng(i))))
    return out


def _timed(fn, n):
    """Median wall time and mean CPU time (all threads; steadier on a busy machine) of ``fn()`` [s]."""
    cpu0 = time.process_time()
    med, _ = median_time(fn, n=n, warmup=1)
    return med, (time.process_time() - cpu0) / (n + 1)


def _per_view(renderer, scene, cams, n):
    """``_timed`` per view of rendering all ``cams`` of ``scene``."""
    renderer.render(scene, *cams[0])  # scene loaded outside the timing: a batch renders 12 views per scene
    wall, cpu = _timed(lambda: [renderer.render(scene, K, T) for K, T in cams], n)
    return wall / len(cams), cpu / len(cams)


@bench("render_view_256")
def render_view_256():
    scenes = _scenes_and_cameras()
    n = 5
    with DepthRenderer(256) as r:
        backend = r.backend
        ours = {kind: _per_view(r, s, c, n) for kind, s, c in scenes}
        switch, _ = median_time(lambda: [r.render(s, *c[0]) for _, s, c in scenes], n=n, warmup=1)
    with DepthRenderer(256, backend="tiny") as tiny:
        base = {kind: _per_view(tiny, s, c, n) for kind, s, c in scenes}
    med, cpu = (float(np.median([t[i] for t in ours.values()])) for i in (0, 1))
    base_med = float(np.median([t[0] for t in base.values()]))
    return {"median_s": med, "n": n * 12 * len(scenes), "views_per_s": 1.0 / med, "backend": backend,
            "cpu_s": cpu, "views_per_cpu_s": 1.0 / cpu, "per_kind_s": {k: t[0] for k, t in ours.items()},
            "scene_load_and_view_s": switch / len(scenes), "baseline": "tinyrenderer", "baseline_s": base_med,
            "baseline_cpu_s": float(np.median([t[1] for t in base.values()])), "ratio": base_med / med}


def _views(per_scene):
    with DepthRenderer(256) as r:
        return [(kind, [View(r.render(s, K, T), K, T) for K, T in c[:per_scene]])
                for kind, s, c in _scenes_and_cameras()]


@bench("esdf_build")
def esdf_build():
    """Build from one 256² view (median over families and views) and from 4 views; vs scipy's EDT; and
    what the patches (the error bound's samples, ``ESDF.surface``) add to a one-view build, against the
    grid alone from the same points in the same run."""
    from scipy.ndimage import distance_transform_edt

    from render.esdf import ESDF, _squared_edt

    views = _views(4)
    n = 5
    single = {kind: [_timed(lambda v=v: ESDF.from_views([v]), n) for v in vs] for kind, vs in views}
    one = [t for ts in single.values() for t in ts]
    four = {kind: median_time(lambda vs=vs: ESDF.from_views(vs), n=n)[0] for kind, vs in views}
    voxels = [ESDF.from_views([v]).grid.size for _, vs in views for v in vs]
    # The two distance transforms of one build, ours (numba) vs scipy's, on a 4-view occupancy grid.
    grid = ESDF.from_views(views[0][1]).grid
    occupied = grid <= 0
    ours, _ = median_time(lambda: (_squared_edt(occupied), _squared_edt(~occupied)), n=n)
    scipy_s, _ = median_time(lambda: (distance_transform_edt(~occupied), distance_transform_edt(occupied)), n=n)
    from render.cameras import backproject

    grid_only = [_timed(lambda v=v: ESDF.from_points(backproject(v.depth, v.K, v.T_base_cam)), n)[0]
                 for _, vs in views for v in vs]
    return {"median_s": float(np.median([t[0] for t in one])), "n": n * len(one),
            "grid_only_s": float(np.median(grid_only)),
            "patches_share": 1.0 - float(np.median(grid_only)) / float(np.median([t[0] for t in one])),
            "cpu_s": float(np.median([t[1] for t in one])),
            "per_kind_s": {kind: float(np.median([t[0] for t in ts])) for kind, ts in single.items()},
            "voxels_median": int(np.median(voxels)), "four_views_s": four, "edt_s": ours,
            "baseline": "scipy distance_transform_edt", "baseline_s": scipy_s, "ratio": scipy_s / ours}


@bench("esdf_query_23k")
def esdf_query_23k():
    """Distance + gradient at 12 × 32 × 60 points (a batch of seeds' sphere centres)."""
    from render.esdf import ESDF

    kind, vs = _views(4)[0]
    esdf = ESDF.from_views(vs)
    lo = esdf.origin
    hi = lo + np.array(esdf.grid.shape) * esdf.voxel
    pts = np.random.default_rng(0).uniform(lo, hi, (12 * 32 * 60, 3))
    med, _ = median_time(lambda: esdf.sdf(pts), n=30)
    return {"median_s": med, "n": 30, "points": len(pts), "scene": kind}
