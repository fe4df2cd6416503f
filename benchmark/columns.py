"""Result folders read as the report reads them: one :class:`Column` per planner configuration in each
experiment (its runs as arrays), grouped by (dataset, split, observation), and the paper's metrics over
a set of runs (:func:`summary`).

Metrics other than success rates are means over successful problems, as in the paper; plan-time
quantiles are over successes too, where a time was recorded.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace

import numpy as np

from benchmark.results import COLUMNS, DB_NAME, read_entries


def distinct_folders(folders: list[str]) -> list[str]:
    """``folders`` without repeats (the same folder named twice, or by two paths), first naming kept."""
    seen, out = set(), []
    for f in folders:
        key = os.path.realpath(f)
        if key not in seen:
            seen.add(key)
            out.append(f)
    return out


@dataclass(frozen=True)
class Column:
    """One planner configuration in one experiment: its ``label`` in the report, ``planner`` (the
    configuration's name, which keeps its colour), ``experiment`` (the problem set's name), ``setup``
    (the experiment's setup with ``planner`` and ``planner_args``), ``runs`` as arrays keyed by column
    name (``(n,)`` each, by problem; object arrays for text and blobs), and the ``sessions`` that ran it."""

    label: str
    setup: dict
    runs: dict[str, np.ndarray]
    folder: str
    planner: str = ""
    experiment: str = ""
    sessions: list[dict] = field(default_factory=list)

    @property
    def group(self) -> tuple[str, str, str]:
        """``(dataset path, split, observation)``: the problem set and observation it is compared within."""
        return (str(self.setup.get("dataset") or ""), str(self.setup.get("split", "")),
                str(self.setup.get("observation", "")))

    @property
    def plain(self) -> bool:
        """Whether this is the planner's default configuration (no ``planner_args``)."""
        return not self.setup.get("planner_args")


def load_columns(folders: list[str]) -> list[Column]:
    """Every planner of every experiment of every folder's results file (any layout, read only),
    labelled ``planner [observation]``; where labels repeat, the experiment and then the folder is added. A
    folder named twice counts once."""
    found = []
    for folder in distinct_folders(folders):
        path = os.path.join(folder, DB_NAME)
        if not os.path.exists(path):
            raise FileNotFoundError(f"no {DB_NAME} in {folder}")
        for entry in read_entries(path):
            e = entry["experiment"]
            runs = {c: _column([r[c] for r in entry["rows"]], t) for c, t in COLUMNS.items()}
            found.append(Column(f"{entry['name']} [{e['observation']}]", {**e["setup"], **entry["settings"]}, runs,
                                folder, entry["name"], e["name"], entry["sessions"]))
    if not found:
        raise ValueError(f"no experiments in {', '.join(folders)}")
    for more in (lambda c: c.experiment.replace(f" [{c.setup.get('observation', '')}]", ""),
                 lambda c: os.path.basename(os.path.normpath(c.folder))):
        labels = [c.label for c in found]
        found = [replace(c, label=f"{c.label} ({more(c)})") if labels.count(c.label) > 1 else c for c in found]
    return found


def _column(values: list, sql_type: str) -> np.ndarray:
    if sql_type == "REAL":
        return np.array([np.nan if v is None else v for v in values], float)
    if sql_type in ("BOOLEAN", "INTEGER", "ENUM"):
        return np.array([0 if v is None else v for v in values], int)
    return np.array(["" if v is None and sql_type != "BLOB" else v for v in values], object)


def groups(cols: list[Column]) -> dict[tuple[str, str, str], list[Column]]:
    """The columns by :attr:`Column.group`, groups in order of first appearance and planners within each
    in the order they first appear anywhere (so a planner has the same row in every group)."""
    order = {p: k for k, p in enumerate(dict.fromkeys(c.planner for c in cols))}
    out: dict[tuple[str, str, str], list[Column]] = {}
    for c in cols:
        out.setdefault(c.group, []).append(c)
    return {k: sorted(v, key=lambda c: order[c.planner]) for k, v in out.items()}


def group_title(group: tuple[str, str, str]) -> str:
    """``dataset.zarr (split) · observation`` of a :attr:`Column.group`."""
    path, split, observation = group
    name = os.path.basename(os.path.normpath(path)) if path else "(no dataset)"
    return f"{name} ({split}) · {observation}"


def subset(runs: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    """The runs where ``mask (n,)`` holds."""
    return {k: v[mask] for k, v in runs.items()}


def summary(runs: dict[str, np.ndarray]) -> dict[str, float]:
    """The paper's metrics of one set of runs (``(n,)`` arrays): success rates [%] over all problems,
    everything else over successes (NaN when there is none); ``timed`` counts the successes with a plan
    time (a scored file may give none)."""
    n = len(runs["problem"])
    ok = runs["success"].astype(bool)
    t = runs["time"][ok]
    t = t[np.isfinite(t)]

    def mean(key):  # over successes where the value is known
        x = runs[key][ok]
        x = x[np.isfinite(x)]
        return float(np.mean(x)) if len(x) else float("nan")

    def q(p):
        return float(np.quantile(t, p)) if len(t) else float("nan")

    def rate(x):
        return 100.0 * np.mean(x) if n else float("nan")

    return {"problems": n, "successes": int(ok.sum()), "timed": len(t), "success": rate(ok),
            "success_loose": rate(runs["success_loose"].astype(bool)),
            "collision_free": rate(runs["solved"].astype(bool) & ~runs["collision"].astype(bool)),
            "time": mean("time"), "time_median": q(0.5), "time_p75": q(0.75), "time_p98": q(0.98),
            **{k: mean(k) for k in ("total_time", "max_jerk", "max_jerk_interior", "path_length_joint_rad",
                                    "path_length_position_m", "path_length_orientation_rad", "motion_time",
                                    "optimal_time", "translation_error_mm", "orientation_error_deg")}}
