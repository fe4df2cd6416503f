"""Summaries of generated scenes and problems, per scene family (pure: numbers in, a table out).

``summarize`` returns ``{kind: row}`` with one flat row per family that has scenes (in the store's
family order, :data:`~datagen.store.dataset.SCENE_KINDS`) plus ``"all"``; every row has the same keys
(see ``columns``), so a caller prints it as a table without knowing the families. A cell is None where
the input does not hold the number (a dataset store keeps no target regions, and its drops only as
totals): "not known", never a zero. An imported store's problems have no origin and no drops (a set's
problems are the file's own): its rows count sets and flagged problems instead.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence

import numpy as np

from datagen.scenes.problems import DROP_REASONS
from datagen.store.dataset import SCENE_KINDS
from datagen.world.scene import Scene
from datagen.world.types import ORIGINS, Problem

# An import's flags of kept problems (pipelines.interop.extra_arrays, without the problems/ prefix).
FLAGS = ("start_collides", "goal_collides", "start_outside_limits", "goal_outside_limits")


def columns(imported: bool = False) -> list[str]:
    """Row keys of :func:`summarize`, in display order (``imported``: of an imported store's table)."""
    cols = ["scenes"]
    for name in ("cuboids", "cylinders", "targets"):
        cols += [f"{name}_min", f"{name}_mean", f"{name}_max"]
    cols += [f"extent_{a}_mean" for a in "xyz"] + ["problems", "problems_no_view"]
    if imported:
        return cols + ["sets"] + [f"flagged_{f}" for f in FLAGS]
    return cols + [f"origin_{o}" for o in ORIGINS] + [f"drop_{r}" for r in DROP_REASONS]


def summarize(scenes: Mapping[int, Scene] | Sequence[Scene], problems: Sequence[Problem] = (),
              drops: Mapping[int, Mapping[str, int]] | None = None, *, drop_totals: Mapping[str, int] | None = None,
              has_targets: bool = True, no_view: Sequence[bool] | None = None, sets: Sequence[str] | None = None,
              flags: Mapping[str, Sequence[bool]] | None = None) -> dict[str, dict[str, float | None]]:
    """Per-family table of obstacle counts, extents, problems by origin and drops by reason.

    ``scenes`` by scene index (a sequence is indexed from 0); ``problems`` refer to them through
    ``Problem.scene``; ``drops`` maps a scene index to its ``make_problems`` drop counts. Where only
    totals are known (a dataset store's ``counts.dropped``), ``drop_totals`` (reason -> count) fills
    the ``all`` row and the families' drop cells are None; ``has_targets=False`` (scenes read back
    from a store) makes the target cells None. ``no_view`` (one bool per problem: no kept view shows
    its goal, as a store's ``problems/views`` says) fills ``problems_no_view``; None where views are not
    known (a work folder's problems, most not rendered). Extents are the mean size [m] of the scenes'
    axis-aligned bounds. ``sets`` (an imported store's set name per problem) makes the table an import's
    (:func:`columns` ``imported``): sets per family, and problems per flag of ``flags`` (flag name in
    :data:`FLAGS` -> one bool per problem), instead of origins and drops.
    """
    for name, per_problem in (("no_view", no_view), ("sets", sets), *(flags or {}).items()):
        if per_problem is not None and len(per_problem) != len(problems):
            raise ValueError(f"{name} has {len(per_problem)} entries for {len(problems)} problems")
    scenes = dict(enumerate(scenes)) if not isinstance(scenes, Mapping) else dict(scenes)
    present = {s.kind for s in scenes.values()}
    kinds = [k for k in SCENE_KINDS if k in present] + sorted(present - set(SCENE_KINDS))
    groups = {k: [i for i, s in scenes.items() if s.kind == k] for k in kinds}
    groups["all"] = list(scenes)
    by_scene, blind = Counter(), Counter()
    origin_of, sets_of, flagged = {}, {}, {f: Counter() for f in (flags or {})}
    for j, p in enumerate(problems):
        if p.scene not in scenes:
            raise ValueError(f"problem refers to scene {p.scene}, which is not among the {len(scenes)} scenes given")
        by_scene[p.scene] += 1
        blind[p.scene] += bool(no_view is not None and no_view[j])
        origin_of.setdefault(p.scene, Counter())[p.origin] += 1
        if sets is not None:
            sets_of.setdefault(p.scene, set()).add(sets[j])
        for f, v in (flags or {}).items():
            flagged[f][p.scene] += bool(v[j])
    drops = drops or {}
    table = {}
    for kind, idx in groups.items():
        row: dict[str, float | None] = {"scenes": len(idx)}
        counts = {"cuboids": [scenes[i].n_cuboids for i in idx], "cylinders": [scenes[i].n_cylinders for i in idx],
                  "targets": [len(scenes[i].targets) for i in idx]}
        for name, values in counts.items():
            v = np.asarray(values, float)
            for stat, f in (("min", np.min), ("mean", np.mean), ("max", np.max)):
                row[f"{name}_{stat}"] = None if name == "targets" and not has_targets else \
                    float(f(v)) if len(v) else 0.0
        sizes = np.array([np.subtract(*scenes[i].bounds()[::-1]) for i in idx]).reshape(-1, 3)
        for a, axis in zip(range(3), "xyz"):
            row[f"extent_{axis}_mean"] = float(sizes[:, a].mean()) if len(sizes) else 0.0
        row["problems"] = sum(by_scene[i] for i in idx)
        row["problems_no_view"] = None if no_view is None else sum(blind[i] for i in idx)
        if sets is not None:
            row["sets"] = len(set().union(*(sets_of.get(i, set()) for i in idx)))
            for f in FLAGS:
                row[f"flagged_{f}"] = sum(flagged[f][i] for i in idx) if f in flagged else None
            table[kind] = row
            continue
        for o in ORIGINS:
            row[f"origin_{o}"] = sum(origin_of.get(i, Counter())[o] for i in idx)
        for r in DROP_REASONS:
            if drop_totals is None:
                row[f"drop_{r}"] = sum(drops.get(i, {}).get(r, 0) for i in idx)
            else:
                row[f"drop_{r}"] = int(drop_totals.get(r, 0)) if kind == "all" else None
        table[kind] = row
    return table
