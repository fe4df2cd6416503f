"""What a work folder holds, read back from its batch files (for ``seeder-data show`` and ``stats``)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from datagen.dataset import depth_from_mm
from datagen.scene import Scene
from datagen.types import Problem, View
from pipelines.batches import batch_status, load, n_batches
from pipelines.config import RunConfig
from pipelines.encoding import problems_from_batch, scenes_from_batch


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
