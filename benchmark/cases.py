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
    """The problems of one split of a dataset (``split`` in SPLIT_OR_ALL), read on access: those of the
    ``sets`` named (set or family names, :mod:`benchmark.selection`; None for all), and of them a
    ``sample`` of that many balanced over the families and sets, drawn with ``seed`` (None for all), in store order."""

    def __init__(self, path: str, split: str = "test", sets: Sequence[str] | None = None,
                 sample: int | None = None, seed: int = 0):
        from benchmark.selection import chosen_sets, stratified_sample
        from datagen.store.dataset import SCENE_KINDS, open_dataset

        if split not in SPLIT_OR_ALL:
            raise ValueError(f"unknown split {split!r}: expected one of {', '.join(SPLIT_OR_ALL)}")
        if sample is not None and sample < 1:
            raise ValueError(f"a sample must hold at least 1 problem, got {sample}")
        self.dataset = open_dataset(path)
        ds = self.dataset
        self.split, self.sets, self.sample, self.seed = split, list(sets) if sets else None, sample, seed
        split_ids = np.arange(ds.n_problems) if split == "all" else ds.problems_in_split(split)
        self.families = np.array(SCENE_KINDS, object)[ds.scene_columns()["kind"][ds.problem_scene]]
        if "problems/label" in ds.root:  # an imported store: the sets its file named
            label = ds["problems/label"]
            self.set_names = np.array(list(label.attrs["labels"]), object)[label[...]]
        else:
            self.set_names = self.families
        self.split_size = len(split_ids)
        if self.sets and len(split_ids):  # an empty split is said as such, not as unknown sets
            split_ids = split_ids[chosen_sets(self.sets, self.set_names[split_ids], self.families[split_ids])]
        self.pool = split_ids  # what the sample is drawn from
        self.indices = split_ids if sample is None else \
            split_ids[stratified_sample(self.set_names[split_ids], self.families[split_ids], sample, seed)]
        self.graph_planner = ds["problems/graph_planner"][...].astype(bool)
        self._scene_cache: tuple[int, Scene] | None = None

    def per_set(self, ids: np.ndarray | None = None) -> dict[str, int]:
        """Problems per set among ``ids`` (default: those taken), the sets in store order."""
        names = self.set_names[self.indices if ids is None else ids].tolist()
        return {k: names.count(k) for k in dict.fromkeys(self.set_names.tolist()) if k in names}

    def selection(self) -> dict:
        """Which of the split's problems are taken, for the experiment's setup (:class:`RunSpec`): the
        ``sets`` asked for, the ``sample`` size and the problems ``taken`` per set; empty for the whole split."""
        if not self.sets and self.sample is None:
            return {}
        return {**({"sets": self.sets} if self.sets else {}),
                **({"sample": self.sample} if self.sample is not None else {}), "taken": self.per_set()}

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
