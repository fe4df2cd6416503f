"""The report's tables, laid out as the field reads them: a section per (dataset, split, observation)
with the planners as rows — the headline metrics, the rest, a breakdown per problem set, the tail by
difficulty (:mod:`benchmark.difficulty`) per set, plan time against the reference planner where both
have successes, failure reasons — and provenance for the whole report.

A cell is "–" where there is nothing to average; a cell over fewer problems than its column's says so.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np

from benchmark.columns import Column, group_title, groups, subset, summary
from benchmark.difficulty import CLASSES, LINE_COLLIDES, LINE_FREE, Difficulty, difficulty, labels_are_experts
from benchmark.results import selection_words


@dataclass(frozen=True)
class Table:
    """One table: ``title``, ``header`` and ``rows`` of cells (text), ``note`` a line under the title."""

    title: str
    header: list[str]
    rows: list[list[str]]
    note: str = ""


Section = tuple[str, list[Table]]  # a heading and its tables

# (summary key, column header, format) of the headline table and of the one with every other metric
HEADLINE = (
    ("problems", "problems", "{:.0f}"),
    ("success", "success δ %", "{:.1f}"),
    ("time", "plan time mean s", "{:.3f}"),
    ("time_p75", "p75 s", "{:.3f}"),
    ("time_p98", "p98 s", "{:.3f}"),
    ("motion_time", "motion time s", "{:.2f}"),
    ("max_jerk", "jerk rad/s³", "{:.0f}"),
    ("path_length_joint_rad", "path joint rad", "{:.2f}"),
    ("path_length_position_m", "path hand m", "{:.3f}"),
)
MORE = (
    ("success_loose", "success δ' %", "{:.1f}"),
    ("collision_free", "solved, collision-free %", "{:.1f}"),
    ("time_median", "plan time median s", "{:.3f}"),
    ("total_time", "total time s", "{:.3f}"),
    ("optimal_time", "toppra time s", "{:.2f}"),
    ("max_jerk_interior", "jerk between waypoints rad/s³", "{:.0f}"),
    ("path_length_orientation_rad", "path hand rotation rad", "{:.2f}"),
    ("translation_error_mm", "goal error mm", "{:.2f}"),
    ("orientation_error_deg", "goal error °", "{:.2f}"),
)


def fmt(spec: str, x) -> str:
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else spec.format(x)


def cell(runs: dict[str, np.ndarray], full: int | None = None) -> str:
    """``success % · mean plan time s`` over ``runs``, with their count where it is not ``full`` ("–" for none)."""
    s = summary(runs)
    n = len(runs["problem"])
    if n == 0:
        return "–"
    return f"{fmt('{:.1f}', s['success'])} % · {fmt('{:.3f}', s['time'])} s" + ("" if n == full else f" (n={n})")


def names_in(group: list[Column]) -> list[str]:
    """Row names of a group's planners: the configuration's name (its section names dataset and
    observation), the column's full label where two share it."""
    short = [c.planner for c in group]
    return [s if short.count(s) == 1 else c.label for s, c in zip(short, group)]


def metric_tables(group: list[Column]) -> list[Table]:
    """The headline table and the one with every other metric: a row per planner, means over successes."""
    sums = [summary(c.runs) for c in group]
    names = names_in(group)
    untimed = [n for n, s in zip(names, sums) if s["successes"] and not s["timed"]]
    note = "means over each planner's successful problems; plan-time quantiles over them too"
    if untimed:
        note += f"; no plan times recorded for {', '.join(untimed)}"
    return [Table("Planners", ["planner"] + [h for _, h, _ in HEADLINE],
                  [[n] + [fmt(f, s[k]) for k, _, f in HEADLINE] for n, s in zip(names, sums)], note),
            Table("More metrics", ["planner"] + [h for _, h, _ in MORE],
                  [[n] + [fmt(f, s[k]) for k, _, f in MORE] for n, s in zip(names, sums)])]


def problem_sets(path: str) -> tuple[np.ndarray, list[str]] | None:
    """An imported dataset's problem sets: ``(P,)`` codes of ``problems/label`` and the names its
    ``labels`` attribute gives them (MπNet's sets, MotionBenchMaker's scenarios); None without."""
    import zarr

    root = zarr.open_group(path, mode="r")
    if "problems/label" not in root:
        return None
    arr = root["problems/label"]
    return np.asarray(arr[...], int), list(arr.attrs.get("labels", []))


def labelled_sets(cols: list[Column], notes: list[str]) -> dict[str, tuple[np.ndarray, list[str]]]:
    """:func:`problem_sets` of the columns' datasets that have them and are still the dataset the runs
    were made on (the hash their sessions recorded); a note says why one is left out."""
    from datagen.store.fingerprint import dataset_hash

    out = {}
    for path in dict.fromkeys(c.setup.get("dataset", "") for c in cols):
        found = problem_sets(path) if path and os.path.exists(path) else None
        if found is None:
            continue
        group = [c for c in cols if c.setup.get("dataset") == path]
        recorded = {x.get("dataset_hash") for c in group for x in c.sessions} - {None, ""}
        largest = max(int(c.runs["problem"].max(initial=-1)) for c in group)
        if (recorded and dataset_hash(path) not in recorded) or largest >= len(found[0]):
            notes.append(f"problem sets of {path} not shown: it is not the dataset the runs were made on")
            continue
        out[path] = found
    return out


def set_names(c: Column, sets: tuple[np.ndarray, list[str]] | None) -> np.ndarray:
    """``(n,)`` object: the problem set of each of ``c``'s runs — an import's set name, else the scene family."""
    if sets is None:
        return c.runs["scene_kind"]
    codes, names = sets
    return np.array([names[k] if 0 <= k < len(names) else str(k) for k in codes[c.runs["problem"]]], object)


def per_set(title: str, group: list[Column], names: list[np.ndarray], masks: list[np.ndarray], note: str = "",
            ) -> Table | None:
    """A row per planner, a column per set (``names``: each column's runs' set names) and one for all, of
    ``success % · mean plan time`` over the runs within ``masks``; None where no run is within them.
    A set's header gives its problem count (the most any planner ran there)."""
    if not any(m.any() for m in masks):
        return None
    present = list(dict.fromkeys(n for ns, m in zip(names, masks) for n in ns[m]))
    full = {k: max(int(np.sum(m & (ns == k))) for ns, m in zip(names, masks)) for k in present}
    every = max(int(m.sum()) for m in masks)
    rows = [[label] + [cell(subset(c.runs, m & (ns == k)), full[k]) for k in present]
            + [cell(subset(c.runs, m), every)] for label, c, ns, m in zip(names_in(group), group, names, masks)]
    return Table(title, ["planner"] + [f"{k} (n={full[k]})" for k in present] + [f"all (n={every})"], rows, note)


def difficulty_tables(group: list[Column], names: list[np.ndarray], d: Difficulty) -> list[Table]:
    """By difficulty: a column per effort class and straight-line verdict, over all sets; then the tail —
    the problems the expert needed more than its first attempt for, those whose straight line collides —
    per set."""
    classes = [d.classes(c.runs["problem"]) for c in group]
    lines = [d.line_class(c.runs["problem"]) for c in group]
    splits = [(k, [cl == k for cl in classes]) for k in CLASSES]
    if d.line is not None:
        splits += [(k, [x == k for x in lines]) for k in (LINE_COLLIDES, LINE_FREE)]
    splits = [(k, ms) for k, ms in splits if any(m.any() for m in ms)]
    full = {k: max(int(m.sum()) for m in ms) for k, ms in splits}
    out = [Table("By difficulty: success · mean plan time", ["planner"] + [f"{k} (n={full[k]})" for k, _ in splits],
                 [[label] + [cell(subset(c.runs, ms[i]), full[k]) for k, ms in splits]
                  for i, (label, c) in enumerate(zip(names_in(group), group))],
                 f"difficulty: {d.source}")]
    hard = [d.hard(c.runs["problem"]) for c in group]
    collides = [x == LINE_COLLIDES for x in lines] if d.line is not None else None
    for title, masks in (("Tail: the expert needed more than its first attempt", hard),
                         ("Tail: the straight line collides", collides)):
        t = per_set(f"{title}, by set", group, names, masks) if masks is not None else None
        if t is not None:
            out.append(t)
    return out


def _both_solved(ref: Column, c: Column, within: np.ndarray | None) -> tuple[float, int]:
    """Mean plan time of ``ref`` ÷ that of ``c`` over the problems both solved successfully (and, where
    given, in ``within``, problem ids), with their count."""
    def times(x):
        ok = x.runs["success"].astype(bool) & np.isfinite(x.runs["time"])
        return dict(zip(x.runs["problem"][ok].tolist(), x.runs["time"][ok]))

    a, b = times(ref), times(c)
    common = sorted(set(a) & set(b) & (set(within.tolist()) if within is not None else set(a)))
    if not common:
        return float("nan"), 0
    ta, tb = np.mean([a[p] for p in common]), np.mean([b[p] for p in common])
    return (ta / tb if tb > 0 else float("nan")), len(common)


def speedups(group: list[Column], d: Difficulty, reference: str) -> Table | None:
    """The paper's speed claim: the ``reference`` planner's plan time (its plain configuration) divided by
    each other planner's, at the mean, p75 and p98 over each one's successes (marked where one success
    stands behind a side) and at the mean over the problems both solved, on all problems and on the tail;
    rows only for planners with timed successes beside a reference with them, columns only where some
    cell has a number. None without such a row."""
    ref = next((c for c in group if c.setup.get("planner") == reference and c.plain), None)
    if ref is None or not summary(ref.runs)["timed"]:
        return None
    p = ref.runs["problem"]
    tails = [("the expert's tail", p[d.hard(p)])]
    if d.line is not None:
        tails.append(("straight line collides", np.array([q for q, hit in d.line.items() if hit])))
    header, rows = ["planner", "mean", "p75", "p98", "mean, both solved"] + \
        [f"mean, both solved: {t}" for t, _ in tails], []
    sr = summary(ref.runs)
    for label, c in zip(names_in(group), group):
        s = summary(c.runs)
        if c is ref or not s["timed"]:
            continue
        one = " (1 success)" if min(sr["timed"], s["timed"]) == 1 else ""  # a quantile of one time
        row = [label] + [_ratio(sr[k], s[k]) + one for k in ("time", "time_p75", "time_p98")]
        for within in [None] + [w for _, w in tails]:
            r, n = _both_solved(ref, c, within)
            row.append("–" if n == 0 else f"{_ratio(r, 1.0)} (n={n})")
        rows.append(row)
    if not rows:
        return None
    keep = [0] + [j for j in range(1, len(header)) if any(r[j] != "–" for r in rows)]
    return Table(f"Plan time against {reference}", [header[j] for j in keep], [[r[j] for j in keep] for r in rows],
                 f"{reference}'s ÷ the planner's (> 1: faster); mean / p75 / p98 over each one's successes, "
                 "'both solved' over the problems both solved (n of them)")


def _ratio(a: float, b: float) -> str:
    r = a / b if b > 0 else float("nan")
    return f"×{r:.2f}" if np.isfinite(r) else "–"


def failure_reason(failure: str, detail: str) -> str:
    """The row of the failure table a run falls in: its code, and for ``no_solution`` the kind of reason
    the planner gave (its detail before the first parenthesis or semicolon, numbers as N)."""
    if failure != "no_solution" or not detail:
        return failure
    kind = re.split(r"[(;]", detail, maxsplit=1)[0].strip()
    return failure + ": " + re.sub(r"[0-9]+(\.[0-9]+)?", "N", kind)


def failures(group: list[Column]) -> Table | None:
    """Failure reasons: a row per reason (most frequent first), a column per planner; None without failures."""
    why = [np.array([failure_reason(f, x) for f, x in zip(c.runs["failure"], c.runs["failure_detail"])], object)
           for c in group]
    reasons = sorted({r for w in why for r in w if r}, key=lambda r: -sum(int(np.sum(w == r)) for w in why))
    if not reasons:
        return None
    return Table("Failure reasons: problems (share of all)", ["reason"] + names_in(group),
                 [[r] + [f"{int(np.sum(w == r))} ({100.0 * np.mean(w == r) if len(w) else 0:.1f} %)" for w in why]
                  for r in reasons])


def _distinct(values) -> str:
    found = list(dict.fromkeys(str(v) for v in values if v not in (None, "")))
    return ", ".join(found) or "–"





def provenance(cols: list[Column]) -> list[Table]:
    """Where the numbers come from: each experiment's problem set (dataset, hash, split, which problems
    were taken) and settings, and each planner's runs — problems, ``--limit``, code version and commit,
    machine and dates of the sessions that ran it."""
    experiments, rows = {}, []
    for c in cols:
        s = c.setup
        thresholds = s.get("thresholds") or {}
        experiments.setdefault((c.folder, c.experiment), [
            c.experiment, s.get("dataset") or "–", _distinct(x.get("dataset_hash") for x in c.sessions),
            s.get("split", "–"), selection_words(s.get("selection") or {}) or "all of the split",
            s.get("observation", "–"), str(s.get("seed", "–")), str(s.get("views", "–")),
            str(s.get("timeout", "–")), f"{thresholds.get('translation_mm', '–')} mm, "
                                        f"{thresholds.get('orientation_deg', '–')}°"])
        limits = [x.get("problem_limit") for x in c.sessions]
        dates = sorted(str(x.get("date")) for x in c.sessions if x.get("date"))
        rows.append([c.label, str(len(c.runs["problem"])),
                     _distinct("all" if v is None else v for v in limits) if c.sessions else "–",
                     _distinct(x.get("version") for x in c.sessions),
                     _distinct(x.get("git_commit") for x in c.sessions),
                     _distinct(f"{x.get('hostname')}: {x.get('cpuinfo')}" for x in c.sessions),
                     f"{dates[0]} – {dates[-1]}" if len(dates) > 1 else _distinct(dates)])
    return [Table("Experiments", ["experiment", "dataset", "dataset hash", "split", "problems taken", "observation",
                                  "seed", "views", "timeout s", "δ"], list(experiments.values())),
            Table("Planners", ["planner", "problems", "--limit", "version", "git commit", "machine", "date"], rows)]


def sections(cols: list[Column], reference: str = "expert",
             sets: dict[str, tuple[np.ndarray, list[str]]] | None = None) -> list[Section]:
    """Every section of the report: one per (dataset, split, observation), then provenance
    (``reference``: see :func:`speedups`; ``sets``: dataset path -> :func:`problem_sets`)."""
    out = []
    labels = {}
    for key, group in groups(cols).items():
        path = key[0]
        if path not in labels:
            labels[path] = labels_are_experts(path)
        d = difficulty(cols, key, labels[path])
        found = (sets or {}).get(path)
        names = [set_names(c, found) for c in group]
        what = "problem set" if found is not None else "scene family"
        tables = metric_tables(group)
        by_set = per_set(f"By {what}: success · mean plan time", group, names,
                         [np.ones(len(c.runs["problem"]), bool) for c in group])
        tables += [by_set] if by_set is not None and len(by_set.header) > 3 else []  # one set: the table above
        tables += difficulty_tables(group, names, d)
        tables += [t for t in (speedups(group, d, reference), failures(group)) if t is not None]
        out.append((group_title(key), tables))
    return out + [("Provenance", provenance(cols))]
