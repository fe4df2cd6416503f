"""Benchmark cases: a problem with everything the runner needs to pose it and score it.

The runner takes any sequence of :class:`Case`; :class:`DatasetCases` reads them from a dataset
split on access (depth images only when a query uses them), tests build small lists by hand.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from datagen.store.splits import SPLIT_OR_ALL
from datagen.world.scene import Scene
from datagen.world.types import Problem, View


@dataclass(frozen=True)
class Case:
    """Problem ``index`` (in the dataset's problems), the ``problem``, its true ``scene``, the depth
    ``views`` whose image shows its goal (any sequence of View), and its labels: ``kind`` (scene
    family) and ``graph_planner`` (the expert needed the graph planner — the difficulty split)."""

    index: int
    problem: Problem
    scene: Scene
    views: Sequence[View]
    kind: str
    graph_planner: bool


def problem_ids(cases: Sequence[Case]) -> np.ndarray:
    """``(n,)`` problem indices of ``cases``, without loading them where the sequence knows them."""
    if isinstance(cases, DatasetCases):
        return cases.indices
    return np.array([c.index for c in cases], dtype=int)


class _Views(Sequence):
    """A problem's views, read from the store when indexed."""

    def __init__(self, dataset, view_ids: list[int]):
        self.dataset, self.view_ids = dataset, view_ids

    def __len__(self) -> int:
        return len(self.view_ids)

    def __getitem__(self, i):
        return self.dataset.view(self.view_ids[i])


class DatasetCases(Sequence):
    """The problems of one split of a dataset (``split`` in SPLIT_OR_ALL), read on access."""

    def __init__(self, path: str, split: str = "test"):
        from datagen.store.dataset import open_dataset

        if split not in SPLIT_OR_ALL:
            raise ValueError(f"unknown split {split!r}: expected one of {', '.join(SPLIT_OR_ALL)}")
        self.dataset = open_dataset(path)
        ds = self.dataset
        self.indices = np.arange(ds.n_problems) if split == "all" else ds.problems_in_split(split)
        self.graph_planner = ds["problems/graph_planner"][...].astype(bool)
        self._scene_cache: tuple[int, Scene] | None = None

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        j = int(self.indices[i])
        ds = self.dataset
        problem = ds.problem(j)
        # problems of one scene are consecutive: keep the last scene
        if self._scene_cache is None or self._scene_cache[0] != problem.scene:
            self._scene_cache = (problem.scene, ds.scene(problem.scene))
        scene = self._scene_cache[1]
        views = _Views(ds, [int(v) for v in ds.problem_views[j] if v >= 0])
        return Case(index=j, problem=problem, scene=scene, views=views, kind=scene.kind,
                    graph_planner=bool(self.graph_planner[j]))
