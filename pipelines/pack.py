"""Pack: a work folder's finished batches into the zarr dataset store (:class:`datagen.dataset.DatasetWriter`)."""

from __future__ import annotations

import re

import numpy as np

from datagen import package_version
from datagen.dataset import (
    SCENE_KINDS,
    SCHEMA,
    VERSION,
    DatasetWriter,
    normalization,
    robot_attrs,
    scene_split,
    scenes_to_columns,
)
from datagen.splits import SPLITS
from pipelines.batches import load, n_batches
from pipelines.config import EXECUTION_KEYS, RunConfig, to_dict
from pipelines.encoding import scenes_from_batch


def pack(cfg: RunConfig, overwrite: bool = False) -> dict:
    """Build the zarr store at ``cfg.out`` from the finished batches; returns the ``counts`` attribute."""
    B = n_batches(cfg)
    scenes, scene_idx = [], []
    kmax = cmax = gmax = 0
    n_problems = n_views = 0
    unsolved: list[str] = []
    dropped: dict[str, int] = {}
    backends = set()
    train_traj = []
    for b in range(B):
        sb, pb, vb = load(cfg, "scenes", b), load(cfg, "problems", b), load(cfg, "solve", b)
        rb = load(cfg, "render", b)
        batch_scenes_ = scenes_from_batch(sb)
        scenes += batch_scenes_
        scene_idx += sb["index"].tolist()
        kmax = max([kmax] + [s.n_cuboids for s in batch_scenes_])
        cmax = max([cmax] + [s.n_cylinders for s in batch_scenes_])
        ok = vb["solved"]
        if ok.any():
            gmax = max(gmax, int(pb["n_goal_ik"][ok].max()))
        n_problems += int(ok.sum())
        n_views += len(rb["view_scene"])
        unsolved += vb["reason"][~ok].tolist()
        for r, n in zip(pb["drop_reasons"].tolist(), pb["drop_counts"].tolist()):
            dropped[r] = dropped.get(r, 0) + int(n)
        backends.add(str(rb["backend"]))
        split = dict(zip(sb["index"].tolist(), sb["split"].tolist()))
        train = np.array([split[s] == SPLITS.index("train") for s in pb["scene"][ok].tolist()], bool)
        train_traj.append(vb["trajectory"][ok][train])
    if scene_idx != list(range(cfg.scenes.count)):
        raise RuntimeError("scene batches do not cover the scene range in order")
    splits = scene_split(cfg.seed, np.arange(cfg.scenes.count))
    graph = 0
    cols = {f"scenes/{k}": v for k, v in scenes_to_columns(scenes, kmax, cmax).items()}
    cols["scenes/split"] = splits
    counts = {"scenes": len(scenes), "problems": n_problems, "views": n_views,
              "unsolved": _tally(unsolved), "dropped": dict(sorted(dropped.items())),
              "scenes_per_kind": {k: int(np.sum(cols["scenes/kind"] == i)) for i, k in enumerate(SCENE_KINDS)}}
    attrs = {"schema": SCHEMA, "version": VERSION, "robot": robot_attrs(),
             "config": data_config(cfg),
             "seed": cfg.seed, "package_version": package_version(),
             "counts": counts, "render_backend": "+".join(sorted(backends)),
             "normalization": normalization(np.concatenate(train_traj) if train_traj else np.zeros((0, 32, 7)))}
    res = cfg.render.resolution
    writer = DatasetWriter(cfg.out, {"scenes": len(scenes), "problems": n_problems, "views": n_views},
                           {"K": kmax, "C": cmax, "G": max(gmax, 1), "M": cfg.render.max_views, "H": res, "W": res},
                           attrs, layout=cfg.pack, overwrite=overwrite)
    try:
        writer.append(cols)
        view_offset = 0
        for b in range(B):
            pb, vb, rb = load(cfg, "problems", b), load(cfg, "solve", b), load(cfg, "render", b)
            ok = vb["solved"]
            goal_ik = np.zeros((int(ok.sum()), max(gmax, 1), 7))
            goal_ik[:, : pb["goal_ik"].shape[1]] = pb["goal_ik"][ok][:, : max(gmax, 1)]
            pv = rb["problem_views"]
            graph += int(vb["graph_planner"][ok].sum())
            writer.append({
                "problems/scene": pb["scene"][ok], "problems/origin": pb["origin"][ok],
                "problems/start_q": pb["start_q"][ok], "problems/goal_pose": pb["goal_pose"][ok],
                "problems/goal_q": pb["goal_q"][ok], "problems/goal_ik": goal_ik,
                "problems/n_goal_ik": pb["n_goal_ik"][ok],
                "problems/trajectory": vb["trajectory"][ok].astype(np.float32), "problems/dt": vb["dt"][ok],
                "problems/graph_planner": vb["graph_planner"][ok], "problems/solve_time": vb["solve_time"][ok],
                "problems/iterations": vb["iterations"][ok],
                "problems/views": np.where(pv >= 0, pv + view_offset, -1).astype(np.int32),
                "views/scene": rb["view_scene"], "views/depth": rb["depth"], "views/K": rb["K"],
                "views/T_base_cam": rb["T_base_cam"]})
            view_offset += len(rb["view_scene"])
        counts["graph_planner"] = graph
        writer.root.attrs["counts"] = counts
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return counts


def data_config(cfg: RunConfig) -> dict:
    """The settings that make the data (not how it was run): the store's ``config`` attribute."""
    return {k: v for k, v in to_dict(cfg).items() if k not in EXECUTION_KEYS}


def _tally(reasons: list[str]) -> dict[str, int]:
    """Count reasons by kind: per-problem details in a trailing "(...)" are dropped."""
    kinds = [re.sub(r"\s*\(.*\)\s*$", "", r) for r in reasons]
    return {k: kinds.count(k) for k in sorted(set(kinds))}
