"""What a work folder holds: its batch files read back (for ``seeder-data show`` and ``stats``), and the
batches dropped after a pack, recorded in ``dropped.json``."""

from __future__ import annotations

import json
import os
from typing import NamedTuple

import numpy as np

from datagen.store.dataset import depth_from_mm
from datagen.world.scene import Scene
from datagen.world.types import Problem, View
from pipelines.batches import batch_path, batch_status, load, n_batches
from pipelines.config import RunConfig
from pipelines.encoding import problems_from_batch, scenes_from_batch

# Stages whose batches a finished run drops (``seeder-data run`` without ``--keep-work``): the render
# batches hold the depth images, nearly all of a work folder's bytes. The small scenes, problems and
# solve batches stay, so a longer run extends the folder recomputing only the render stage.
DROPPED_STAGES = ("render",)
DROPPED = "dropped.json"  # {stage: {batch index: fingerprint of the dropped file}}


class Shown(NamedTuple):
    """One problem as ``seeder-data show`` draws it."""

    scene: Scene
    problem: Problem
    views: list[View]  # the kept views that show its goal
    view_names: list[str]  # where each of them is stored, for titles
    trajectory: np.ndarray | None  # the expert's (T, 7) [rad]; None when there is none (yet)


def work_problem(cfg: RunConfig, j: int) -> Shown:
    """Problem ``j`` of a work folder (counting every sampled problem, batch by batch), its scene, its
    expert trajectory (none before the solve stage, or if it was not solved) and the views that show
    its goal (none before the render stage)."""
    start = 0
    for b in range(n_batches(cfg)):
        pb = load(cfg, "problems", b)
        n = len(pb["scene"])
        if j < start + n:
            k = j - start
            sb = load(cfg, "scenes", b)
            problem = problems_from_batch(pb)[k]
            scene = scenes_from_batch(sb)[sb["index"].tolist().index(problem.scene)]
            views: list[View] = []
            names: list[str] = []
            trajectory = None
            if batch_status(cfg, "solve", b) == "ok":
                solved = load(cfg, "solve", b)
                trajectory = solved["trajectory"][k] if solved["solved"][k] else None
                if trajectory is not None and batch_status(cfg, "render", b) == "ok":
                    rb = load(cfg, "render", b)
                    row = [int(v) for v in rb["problem_views"][int(np.sum(solved["solved"][:k]))] if v >= 0]
                    views = [View(depth_from_mm(rb["depth"][v]), rb["K"][v], rb["T_base_cam"][v]) for v in row]
                    names = [f"render batch {b} view {v}" for v in row]
            return Shown(scene, problem, views, names, trajectory)
        start += n
    raise IndexError(f"problem {j} out of range: the work folder has {start} problems")


def work_contents(cfg: RunConfig) -> tuple[dict[int, Scene], list[Problem], dict[int, dict[str, int]]]:
    """Scenes by index, every sampled problem, and drops per scene of a work folder's finished batches."""
    scenes: dict[int, Scene] = {}
    problems: list[Problem] = []
    drops: dict[int, dict[str, int]] = {}
    for b in range(n_batches(cfg)):
        if batch_status(cfg, "scenes", b) != "ok":
            continue
        sb = load(cfg, "scenes", b)
        scenes.update(zip(sb["index"].tolist(), scenes_from_batch(sb)))
        if batch_status(cfg, "problems", b) == "ok":
            pb = load(cfg, "problems", b)
            problems += problems_from_batch(pb)
            for s, r, n in zip(pb["drop_scene"].tolist(), pb["drop_reasons"].tolist(), pb["drop_counts"].tolist()):
                drops.setdefault(s, {})[r] = n
    return scenes, problems, drops


def dropped_batches(work: str) -> dict[str, dict[str, str]]:
    """``{stage: {batch index (str): fingerprint}}`` of the batch files dropped from ``work`` after a
    pack; empty if none were (or the record is unreadable: then they count as missing, recomputed)."""
    try:
        with open(os.path.join(work, DROPPED)) as fh:
            record = json.load(fh)
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def drop_batches(cfg: RunConfig, stages: tuple[str, ...] = DROPPED_STAGES) -> int:
    """Delete the batch files of ``stages`` once packed, recording the fingerprint each one carries first
    (written atomically), so :func:`pipelines.execution.up_to_date` knows the store holds their data and a
    finished run still reruns as a no-op. Returns the bytes freed."""
    record = dropped_batches(cfg.work_dir)
    paths = []
    for stage in stages:
        for b in range(n_batches(cfg)):
            path = batch_path(cfg.work_dir, stage, b)
            if os.path.exists(path):
                with np.load(path, allow_pickle=False) as z:  # the file's own, not the one expected now
                    record.setdefault(stage, {})[str(b)] = str(z["__fingerprint__"])
                paths.append(path)
    if not paths:
        return 0
    target = os.path.join(cfg.work_dir, DROPPED)
    with open(f"{target}.tmp-{os.getpid()}", "w") as fh:
        json.dump(record, fh)
    os.replace(f"{target}.tmp-{os.getpid()}", target)
    freed = 0
    for path in paths:
        freed += os.path.getsize(path)
        os.remove(path)
    return freed
