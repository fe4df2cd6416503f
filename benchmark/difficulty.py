"""How hard each problem is, as the report splits it: by the expert's own effort and by whether the
straight line to the goal collides — the paper's "more complicated problems", where a seeder pays.

The expert's effort comes from the benchmark's own ``expert`` run when the report has one on the
dataset (its phases say which stages ran: ``attempt 1``, ``attempt 2``, …, ``graph``; the same
observation's run first, else another's), else from the dataset's labels where they are its expert's
(``problems/graph_planner``: the optimizer needed BIT* seeds), and is "unknown" where nothing says: an
imported store's labels are not an expert's. The straight line is the benchmark's ``linear`` run (the
line to the nearest collision-free IK goal), judged by ground truth.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass

import numpy as np

from benchmark.columns import Column
from benchmark.results import UNTIMED

FIRST = "expert: first attempt"
MORE = "expert: more attempts or BIT*"
FAILED = "expert: no plan"
LABEL_EASY = "dataset's expert: straight-line seeds"
LABEL_HARD = "dataset's expert: needed BIT*"
UNKNOWN = "expert: unknown"
CLASSES = (FIRST, MORE, FAILED, LABEL_EASY, LABEL_HARD, UNKNOWN)  # table order
HARD = (MORE, LABEL_HARD)  # the tail by the expert's effort
LINE_COLLIDES, LINE_FREE = "straight line collides", "straight line free"


def effort(solved: bool, failure: str, phase_times: str) -> str:
    """The expert's effort on one problem from its run: :data:`FAILED` when it returned no plan,
    :data:`MORE` when it needed a second straight-line attempt or the graph planner, :data:`FIRST` when
    the first attempt did, :data:`UNKNOWN` when the run cannot say (never planned; no phases recorded)."""
    if failure in UNTIMED:
        return UNKNOWN
    if not solved:
        return FAILED
    stages = json.loads(phase_times or "{}")
    attempts = [int(m.group(1)) for k in stages if (m := re.fullmatch(r"attempt (\d+)", k))]
    if "graph" in stages or max(attempts, default=0) > 1:
        return MORE
    return FIRST if attempts else UNKNOWN


def labels_are_experts(path: str) -> bool | None:
    """Whether the store at ``path`` holds its own expert's trajectories (so ``problems/graph_planner`` is
    that expert's label): False for an imported store, None where the store cannot be read."""
    import zarr

    if not path or not os.path.exists(path):
        return None
    try:
        config = zarr.open_group(path, mode="r").attrs.get("config", {})
    except Exception:  # noqa: BLE001 — any unreadable store: nothing says
        return None
    return "import" not in (config or {})


def _peer(cols: list[Column], group: tuple[str, str, str], planner: str) -> Column | None:
    """The plain ``planner`` run on the group's dataset and split: the group's own observation first."""
    same = [c for c in cols if c.setup.get("planner") == planner and c.plain and c.group[:2] == group[:2]]
    return next((c for c in same if c.group == group), same[0] if same else None)


@dataclass(frozen=True)
class Difficulty:
    """Per problem: the expert's effort (``effort``: problem -> one of :data:`CLASSES`) and whether the
    straight line collides (``line``: problem -> bool, for the problems the linear run planned; None
    without a ``linear`` run), with ``source``, a sentence saying where each comes from."""

    effort: dict[int, str]
    line: dict[int, bool] | None
    source: str

    def classes(self, problems: np.ndarray) -> np.ndarray:
        """``(n,)`` object: the effort class of each of ``problems (n,)``."""
        return np.array([self.effort.get(int(p), UNKNOWN) for p in problems], object)

    def hard(self, problems: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: where the expert needed more than its first attempt (or the dataset says BIT*)."""
        return np.isin(self.classes(problems), HARD)

    def line_class(self, problems: np.ndarray) -> np.ndarray | None:
        """``(n,)`` object: :data:`LINE_COLLIDES`, :data:`LINE_FREE`, or '' where the linear run made no
        line (no IK goal, never planned); None without a linear run."""
        if self.line is None:
            return None
        return np.array([{True: LINE_COLLIDES, False: LINE_FREE}.get(self.line.get(int(p)), "") for p in problems],
                        object)


def difficulty(cols: list[Column], group: tuple[str, str, str], labels: bool | None) -> Difficulty:
    """The :class:`Difficulty` of the problems of ``group`` (a :attr:`Column.group`) from the report's
    columns ``cols`` and ``labels`` (:func:`labels_are_experts` of the group's dataset)."""
    found, said = {}, []
    expert = _peer(cols, group, "expert")
    if expert is not None:
        r = expert.runs
        found = {int(p): effort(bool(s), f, t) for p, s, f, t in
                 zip(r["problem"], r["solved"], r["failure"], r["phase_times"])}
        found = {p: e for p, e in found.items() if e != UNKNOWN}
        if found:
            said.append(f"the expert's effort from its {expert.label} run here")
    group_cols = [c for c in cols if c.group == group]
    if labels and group_cols:
        r = group_cols[0].runs
        labelled = {int(p): LABEL_HARD if g else LABEL_EASY for p, g in zip(r["problem"], r["graph_planner"])}
        if len(labelled) > len(found):
            said.append("the dataset's expert labels" + (" where that run has no word" if found else ""))
        found = {**labelled, **found}
    if not said:
        said.append("the expert's effort unknown (no expert run on this dataset in the report"
                    + (", and an imported store's labels are not an expert's)" if labels is False else
                       ", and the dataset's labels cannot be read)" if labels is None else ")"))
    linear = _peer(cols, group, "linear")
    line = None
    if linear is not None:
        r = linear.runs
        line = {int(p): bool(c) for p, c, s in zip(r["problem"], r["collision"], r["solved"]) if s}
        said.append(f"the straight line from the {linear.label} run")
    else:
        said.append("no linear run, so no straight-line split")
    return Difficulty(found, line, "; ".join(said))
