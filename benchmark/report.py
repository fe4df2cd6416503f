"""The report: result folders -> the paper's table (one column per planner configuration and
observation), plan-time ratios, splits by scene family, difficulty and an imported set's problem
sets, failure reasons, provenance, plots, and one merged Planner Arena database.

Metrics other than success rates are means over successful problems, as in the paper; plan-time
quantiles are over successes too. The success-vs-budget plot counts all problems. Every plot gives a
planner the same colour.
"""

from __future__ import annotations

import contextlib
import html
import os
import re
from dataclasses import dataclass, field, replace

import numpy as np

from benchmark.results import (
    COLUMNS,
    DB_NAME,
    ResultsDB,
    ResultsError,
    check_folder,
    code_version,
    decode_trajectory,
    git_commit,
    now,
    read_entries,
)

DIFFICULTY = {False: "linear seeds suffice", True: "needed the graph planner"}
MERGED_BESIDE_INPUT = "merged.sqlite"  # the merged database's name where the report folder is an input
# A table only a report's merged database has: how a report folder's own database is told from a run's
# results (which `report --out` must never replace without --overwrite).
REPORT_STAMP = "seeder_report"


def distinct_folders(folders: list[str]) -> list[str]:
    """``folders`` without repeats (the same folder named twice, or by two paths), first naming kept."""
    seen, out = set(), []
    for f in folders:
        key = os.path.realpath(f)
        if key not in seen:
            seen.add(key)
            out.append(f)
    return out


def is_report_database(path: str) -> bool:
    """Whether the file ``path`` is a merged database a report wrote (it carries :data:`REPORT_STAMP`)."""
    import sqlite3

    try:
        conn = sqlite3.connect(path)  # not mode=ro: that leaves a WAL file's -wal / -shm behind
        try:
            conn.execute("PRAGMA query_only = ON")
            return conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?",
                                (REPORT_STAMP,)).fetchone() is not None
        finally:
            conn.close()
    except sqlite3.Error:
        return False


def merged_name(folders: list[str], out: str) -> str:
    """The merged database's file name in ``out``: ``results.sqlite``, or :data:`MERGED_BESIDE_INPUT` where
    ``out`` is one of the input ``folders`` (whose results it would replace)."""
    inputs = {os.path.realpath(os.path.join(f, DB_NAME)) for f in folders}
    return MERGED_BESIDE_INPUT if os.path.realpath(os.path.join(out, DB_NAME)) in inputs else DB_NAME


def check_report_target(folders: list[str], out: str, overwrite: bool) -> None:
    """Refuse (:class:`~benchmark.results.ResultsError`) a report folder ``out`` that cannot be written, or
    whose report or database would be replaced without ``overwrite``. A database there that is not a
    report's (another run's ``results.sqlite``) is named as such, so nobody replaces results by mistake."""
    check_folder(out)
    target = os.path.join(out, merged_name(folders, out))
    if os.path.isdir(target):
        raise ResultsError(f"{target} is a folder, not a database a report can replace")
    if overwrite:
        return
    if os.path.exists(target) and not is_report_database(target):
        raise ResultsError(f"{target} holds results that are not a report's (another run's?): pass --overwrite "
                           f"to replace them with the merged database, or pick another --out")
    if os.path.exists(os.path.join(out, "report.md")) or os.path.exists(target):
        raise ResultsError(f"{out} already holds a report (use --overwrite)")


@dataclass(frozen=True)
class Column:
    """One planner configuration in one experiment: its ``label`` in the report, ``planner`` (the
    configuration's name, which keeps its colour), ``experiment`` (the problem set's name), ``setup``
    (the experiment's setup with ``planner`` and ``planner_args``), ``runs`` as arrays keyed by column
    name (``(n,)`` each; object arrays for text and blobs), and the ``sessions`` that ran it."""

    label: str
    setup: dict
    runs: dict[str, np.ndarray]
    folder: str
    planner: str = ""
    experiment: str = ""
    sessions: list[dict] = field(default_factory=list)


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


def summary(runs: dict[str, np.ndarray]) -> dict[str, float]:
    """The paper's metrics of one set of runs (``(n,)`` arrays): success rates [%] over all problems,
    everything else over successes (NaN when there is none)."""
    n = len(runs["problem"])
    ok = runs["success"].astype(bool)
    t = runs["time"][ok]

    def mean(key):  # over successes where the value is known (a file may give no times)
        x = runs[key][ok]
        x = x[np.isfinite(x)]
        return float(np.mean(x)) if len(x) else float("nan")

    def q(p):
        x = t[np.isfinite(t)]
        return float(np.quantile(x, p)) if len(x) else float("nan")

    return {"problems": n, "success": 100.0 * ok.mean() if n else float("nan"),
            "success_loose": 100.0 * runs["success_loose"].astype(bool).mean() if n else float("nan"),
            "collision_free": 100.0 * (runs["solved"].astype(bool) & ~runs["collision"].astype(bool)).mean()
            if n else float("nan"),
            "time": mean("time"), "time_median": q(0.5), "time_p75": q(0.75), "time_p98": q(0.98),
            "total_time": mean("total_time"), "max_jerk": mean("max_jerk"),
            "max_jerk_interior": mean("max_jerk_interior"), "path_length_joint_rad": mean("path_length_joint_rad"),
            "path_length_position_m": mean("path_length_position_m"),
            "path_length_orientation_rad": mean("path_length_orientation_rad"), "motion_time": mean("motion_time"),
            "optimal_time": mean("optimal_time"), "translation_error_mm": mean("translation_error_mm"),
            "orientation_error_deg": mean("orientation_error_deg")}


# (key, row label, format) of the paper's table
TABLE_ROWS = (
    ("problems", "problems", "{:.0f}"),
    ("success", "success rate δ (5 mm, 2.86°) %", "{:.1f}"),
    ("success_loose", "success rate δ' (1 cm, 15°) %", "{:.1f}"),
    ("collision_free", "solved and collision-free %", "{:.1f}"),
    ("time", "plan time mean s", "{:.3f}"),
    ("time_median", "plan time median s", "{:.3f}"),
    ("time_p75", "plan time p75 s", "{:.3f}"),
    ("time_p98", "plan time p98 s", "{:.3f}"),
    ("total_time", "total time mean s (plan + perception)", "{:.3f}"),
    ("max_jerk", "jerk as executed, rest to rest (max over steps, joints) rad/s³", "{:.1f}"),
    ("max_jerk_interior", "jerk between the waypoints only rad/s³", "{:.1f}"),
    ("path_length_joint_rad", "path length, joint space rad", "{:.2f}"),
    ("path_length_position_m", "path length, hand position m", "{:.3f}"),
    ("path_length_orientation_rad", "path length, hand orientation rad", "{:.2f}"),
    ("motion_time", "motion time s (planner's timing)", "{:.2f}"),
    ("optimal_time", "motion time s (toppra time-optimal)", "{:.2f}"),
    ("translation_error_mm", "translation error mm", "{:.2f}"),
    ("orientation_error_deg", "orientation error °", "{:.2f}"),
)


def _fmt(fmt: str, x: float) -> str:
    return "–" if x is None or (isinstance(x, float) and np.isnan(x)) else fmt.format(x)


def subset(runs: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[mask] for k, v in runs.items()}


def _peer(cols: list[Column], c: Column, planner: str) -> Column | None:
    """The plain-configuration run of ``planner`` on ``c``'s observation, dataset and split, if any."""
    return next((r for r in cols if r.setup.get("planner") == planner and not r.setup.get("planner_args")
                 and all(r.setup.get(k) == c.setup.get(k) for k in ("observation", "dataset", "split"))), None)


def hard_problems(cols: list[Column], c: Column) -> np.ndarray | None:
    """Problem ids where the ``linear`` run beside ``c`` collided: the straight line to an IK goal cuts
    through the scene, so a seed has to know the way round (None without such a run). A stand-in for
    "needed the graph planner" where that label is rare."""
    lin = _peer(cols, c, "linear")
    return None if lin is None else lin.runs["problem"][lin.runs["collision"] == 1]


def _difficulty_masks(x: Column, hard: np.ndarray | None) -> list[np.ndarray]:
    """Masks of ``x``'s runs: all problems, those that needed the graph planner, those in ``hard``."""
    return [np.ones(len(x.runs["problem"]), bool), x.runs["graph_planner"] == 1,
            np.isin(x.runs["problem"], [] if hard is None else hard)]


def _ratio(a: float, b: float, n: int, note: str) -> str:
    """``a / b`` as a table cell, ``note`` added where only one success stands behind it (``n``)."""
    r = a / b if b > 0 else float("nan")
    return "–" if not np.isfinite(r) else f"×{r:.2f}" + (f" ({note})" if n == 1 else "")


def both_solved_ratio(ref: Column, c: Column, mask_ref: np.ndarray, mask_c: np.ndarray) -> str:
    """Mean plan time of ``ref`` ÷ that of ``c`` over the problems (within the masks) both solved
    successfully, with their count: the comparable ratio (per-planner figures average different problems)."""
    ok_ref = mask_ref & ref.runs["success"].astype(bool)
    ok_c = mask_c & c.runs["success"].astype(bool)
    common = np.intersect1d(ref.runs["problem"][ok_ref], c.runs["problem"][ok_c])
    if len(common) == 0:
        return "– (n=0)"
    t_ref = np.nanmean(ref.runs["time"][ok_ref][np.isin(ref.runs["problem"][ok_ref], common)])
    t_c = np.nanmean(c.runs["time"][ok_c][np.isin(c.runs["problem"][ok_c], common)])
    r = t_ref / t_c if t_c > 0 else float("nan")
    return f"{'×' + format(r, '.2f') if np.isfinite(r) else '–'} (n={len(common)})"


def speedups(cols: list[Column], reference: str = "expert") -> tuple[str, list[str], list[list[str]]] | None:
    """The paper's speed claim as a table: the ``reference`` planner's plan time (its plain configuration,
    same observation and dataset) divided by each other column's — at the mean, p75 and p98 over each
    one's successes, and at the mean over the problems both solved — on all problems, on those that needed
    the graph planner and on those whose straight line collides (:func:`hard_problems`); None without a
    reference. A per-planner ratio with a single success behind it is marked."""
    keys = ("time", "time_p75", "time_p98")
    rows = []
    for c in cols:
        ref = _peer(cols, c, reference)
        if ref is None or ref is c:
            continue
        hard = hard_problems(cols, c)
        cells = []
        for ma, mb in zip(_difficulty_masks(ref, hard), _difficulty_masks(c, hard)):
            a, b = subset(ref.runs, ma), subset(c.runs, mb)
            sa, sb = summary(a), summary(b)
            n = min(int(a["success"].sum()), int(b["success"].sum()))
            cells += [_ratio(sa[k], sb[k], n, "1 success") for k in keys] + [both_solved_ratio(ref, c, ma, mb)]
        rows.append([c.label] + cells)
    if not rows:
        return None
    header = ["planner"]
    for where in ("", " (needed the graph planner)", " (straight line collides)"):
        header += [f"mean{where}", f"p75{where}", f"p98{where}", f"mean, both solved{where}"]
    return (f"Plan time against {reference}: {reference}'s ÷ the planner's (> 1: faster; mean / p75 / p98 over "
            "each one's successes; 'both solved': means over the problems both solved, n of them)", header, rows)


def problem_sets(path: str) -> tuple[np.ndarray, list[str]] | None:
    """An imported dataset's problem sets: ``(P,)`` codes of ``problems/label`` and the names its
    ``labels`` attribute gives them (MπNet's sets, MotionBenchMaker's scenarios); None without."""
    import zarr

    root = zarr.open_group(path, mode="r")
    if "problems/label" not in root:
        return None
    arr = root["problems/label"]
    return np.asarray(arr[...], int), list(arr.attrs.get("labels", []))


def problem_set_tables(cols: list[Column], sets: dict[str, tuple[np.ndarray, list[str]]]) -> list[tuple]:
    """Per problem set of each labelled dataset (``sets``: dataset path -> :func:`problem_sets`), as the
    published tables are laid out: a row per planner, a column per set and one for all; success δ % and
    mean plan time over successes. A header gives a set's problem count; a cell run on fewer says so."""
    out = []
    for path, (codes, names) in sets.items():
        group = [c for c in cols if c.setup.get("dataset") == path]
        if not group:
            continue
        per = [codes[c.runs["problem"]] for c in group]
        present = [k for k in range(len(names)) if any(np.any(p == k) for p in per)]
        full = {k: max(int(np.sum(p == k)) for p in per) for k in present}
        header = ["planner"] + [f"{names[k]} (n={full[k]})" for k in present] + ["all"]
        for key, what, fmt in (("success", "success δ %", "{:.1f}"), ("time", "mean plan time s", "{:.3f}")):
            rows = []
            for c, p in zip(group, per):
                cells = []
                for k in present:
                    m = p == k
                    cells.append(_fmt(fmt, summary(subset(c.runs, m))[key]) +
                                 ("" if m.sum() == full[k] else f" (n={int(m.sum())})"))
                rows.append([c.label] + cells + [_fmt(fmt, summary(c.runs)[key])])
            out.append((f"By problem set of {os.path.basename(os.path.normpath(path))}: {what}", header, rows))
    return out


def _distinct(values) -> str:
    found = list(dict.fromkeys(str(v) for v in values if v not in (None, "")))
    return ", ".join(found) or "–"


def provenance(cols: list[Column]) -> list[tuple]:
    """Where the numbers come from: each experiment's problem set and settings, and each planner's
    runs — problems, ``--limit``, code version and commit, machine and dates of the sessions that ran it."""
    experiments, rows = {}, []
    for c in cols:
        s = c.setup
        thresholds = s.get("thresholds") or {}
        experiments.setdefault((c.folder, c.experiment), [
            c.experiment, s.get("dataset") or "–", _distinct(x.get("dataset_hash") for x in c.sessions),
            s.get("split", "–"), s.get("observation", "–"), str(s.get("seed", "–")), str(s.get("views", "–")),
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
    return [("Provenance: experiments", ["experiment", "dataset", "dataset hash", "split", "observation", "seed",
                                         "views", "timeout s", "δ"], list(experiments.values())),
            ("Provenance: planners", ["planner", "problems", "--limit", "version", "git commit", "machine", "date"],
             rows)]


def tables(cols: list[Column], reference: str = "expert",
           sets: dict[str, tuple[np.ndarray, list[str]]] | None = None) -> list[tuple[str, list[str], list[list[str]]]]:
    """``(title, header, rows)`` of every table in the report (``reference``: see :func:`speedups`;
    ``sets``: see :func:`problem_set_tables`)."""
    header = ["metric"] + [c.label for c in cols]
    sums = [summary(c.runs) for c in cols]
    out = [("Main table (means over successful problems)", header,
            [[label] + [_fmt(fmt, s[key]) for s in sums] for key, label, fmt in TABLE_ROWS])]

    def cell(c: Column, m: np.ndarray | None) -> str:
        if m is None:
            return "–"
        s = summary(subset(c.runs, m))
        return f"{_fmt('{:.1f}', s['success'])} % · {_fmt('{:.3f}', s['time'])} s (n={int(m.sum())})"

    def split(title, key, values, names, first):
        rows = [[names(v)] + [cell(c, c.runs[key] == v) for c in cols] for v in values]
        out.append((title, [first] + header[1:], rows))

    speed = speedups(cols, reference)
    if speed is not None:
        out.append(speed)
    out += problem_set_tables(cols, sets or {})
    kinds = sorted({k for c in cols for k in c.runs["scene_kind"]})
    split("By scene family: success · mean plan time", "scene_kind", kinds, str, "scene family")
    split("By difficulty: success · mean plan time", "graph_planner", [0, 1], lambda v: DIFFICULTY[bool(v)],
          "expert trajectory")
    hard = [hard_problems(cols, c) for c in cols]
    if any(h is not None for h in hard):
        out[-1][2].append(["straight line collides (linear's collision)"] +
                          [cell(c, None if h is None else np.isin(c.runs["problem"], h)) for c, h in zip(cols, hard)])
    why = [np.array([failure_reason(f, d) for f, d in zip(c.runs["failure"], c.runs["failure_detail"])], object)
           for c in cols]
    reasons = sorted({r for w in why for r in w if r}, key=lambda r: -sum(int(np.sum(w == r)) for w in why))
    out.append(("Failure reasons: problems (share of all)", ["reason"] + header[1:],
                [[r] + [f"{int(np.sum(w == r))} ({100.0 * np.mean(w == r) if len(w) else 0:.1f} %)" for w in why]
                 for r in reasons]))
    return out + provenance(cols)


def failure_reason(failure: str, detail: str) -> str:
    """The row of the failure table a run falls in: its code, and for ``no_solution`` the kind of reason
    the planner gave (its detail before the first parenthesis or semicolon, numbers as N)."""
    if failure != "no_solution" or not detail:
        return failure
    kind = re.split(r"[(;]", detail, maxsplit=1)[0].strip()
    return failure + ": " + re.sub(r"[0-9]+(\.[0-9]+)?", "N", kind)


def markdown(title_tables, images: list[str], notes: list[str]) -> str:
    parts = ["# seeder-bench report", ""]
    for title, header, rows in title_tables:
        parts += [f"## {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        parts += ["| " + " | ".join(r) + " |" for r in rows]
        parts.append("")
    parts += [f"![{os.path.splitext(p)[0]}]({p})" for p in images]
    parts += [""] + [f"- {n}" for n in notes]
    return "\n".join(parts) + "\n"


def html_page(title_tables, images: list[str], notes: list[str]) -> str:
    esc = html.escape
    body = ["<h1>seeder-bench report</h1>"]
    for title, header, rows in title_tables:
        body.append(f"<h2>{esc(title)}</h2><table><tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr>")
        body += ["<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows]
        body.append("</table>")
    body += [f'<p><img src="{esc(p)}" alt="{esc(p)}"></p>' for p in images]
    body += ["<ul>"] + [f"<li>{esc(n)}</li>" for n in notes] + ["</ul>"]
    style = ("body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}td:first-child{text-align:left}"
             "img{max-width:100%}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>seeder-bench report</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n")


def _by_observation(cols: list[Column]) -> dict[str, list[Column]]:
    groups: dict[str, list[Column]] = {}
    for c in cols:
        groups.setdefault(str(c.setup.get("observation", "")), []).append(c)
    return groups


def planner_colours(cols: list[Column]) -> dict[str, tuple]:
    """A fixed colour per planner configuration (by first appearance), the same in every plot and panel."""
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(c.planner for c in cols))
    cmap = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    return {n: cmap(i % cmap.N) for i, n in enumerate(names)}


def _log_seconds(ax, axis: str, values: np.ndarray) -> None:
    """A log time axis over the positive finite ``values`` (a decade when there are none), ticks
    labelled as plain numbers (0.01, 0.1, 1, 10) rather than powers of ten — and at 2 and 5 too where
    the axis spans under two decades, so it always shows several labels."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    v = values[np.isfinite(values) & (values > 0)]
    lo, hi = (v.min() / 2, v.max() * 2) if len(v) else (1e-3, 1.0)
    hi = max(hi, lo * 10)
    a = ax.xaxis if axis == "x" else ax.yaxis
    (ax.set_xscale if axis == "x" else ax.set_yscale)("log")
    (ax.set_xlim if axis == "x" else ax.set_ylim)(lo, hi)
    a.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0) if hi / lo < 100 else (1.0,)))
    a.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    a.set_minor_formatter(NullFormatter())


def plot_plan_time(cols: list[Column], path: str) -> None:
    """Plan-time quantile bars per planner (the paper's Fig. 2), over successful problems: horizontal
    bars in the planner's colour, a hatch per quantile, one panel per observation; a planner without a
    success is marked "0 successes" instead of an empty row."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    keys = [("time", "mean", ""), ("time_median", "median", "//"), ("time_p75", "p75", ".."), ("time_p98", "p98", "xx")]
    colours = planner_colours(cols)
    groups = _by_observation(cols)
    tallest = max(len(g) for g in groups.values())
    fig, axes = plt.subplots(1, len(groups), figsize=(7.5 * len(groups), 1.7 + 0.42 * tallest), squeeze=False)
    width = 0.8 / len(keys)
    for ax, (obs, group) in zip(axes[0], groups.items()):
        sums = [summary(c.runs) for c in group]
        y = np.arange(len(group))[::-1]  # first planner on top
        values = np.array([[s[key] for key, _, _ in keys] for s in sums])
        _log_seconds(ax, "x", values)
        for k, (_, _, hatch) in enumerate(keys):
            ok = np.isfinite(values[:, k]) & (values[:, k] > 0)
            ax.barh(y[ok] - (k - (len(keys) - 1) / 2) * width, values[ok, k], width, hatch=hatch,
                    color=[colours[c.planner] for c, o in zip(group, ok) if o], edgecolor="0.25", linewidth=0.4)
        for yi, c, v in zip(y, group, values):
            if not np.isfinite(v).any():
                ax.text(ax.get_xlim()[0] * 1.15, yi, "0 successes", va="center", fontsize=7, color=colours[c.planner])
        ax.set_yticks(y, [c.label.replace(f" [{obs}]", "") for c in group], fontsize=7)
        ax.set_ylim(-0.6, len(group) - 0.4)
        ax.set_xlabel("plan time [s] (successful problems)")
        ax.set_title(f"{obs} observation" if obs else "", fontsize=10, pad=22)  # above the legend
        ax.grid(axis="x", which="major", alpha=0.3)
        ax.legend([Patch(facecolor="0.85", edgecolor="0.25", hatch=h) for _, _, h in keys], [n for _, n, _ in keys],
                  fontsize=7, ncols=len(keys), loc="lower center", bbox_to_anchor=(0.5, 1.04), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_success_vs_budget(cols: list[Column], path: str) -> None:
    """Share of all problems solved successfully within a plan-time budget, one panel per observation,
    each planner in its colour (the legend below each panel, so long names and many runs stay readable)."""
    import matplotlib.pyplot as plt

    times = np.concatenate([c.runs["time"][c.runs["success"].astype(bool)] for c in cols])
    times = times[np.isfinite(times) & (times > 0)]
    lo = max(1e-4, times.min() / 2) if len(times) else 1e-3
    hi = max(lo * 10, times.max() * 1.5) if len(times) else 1.0
    budgets = np.geomspace(lo, hi, 200)
    colours = planner_colours(cols)
    groups = _by_observation(cols)
    tallest = max(len(g) for g in groups.values())
    fig, axes = plt.subplots(1, len(groups), figsize=(6.5 * len(groups), 4.0 + 0.16 * tallest), squeeze=False)
    for ax, (obs, group) in zip(axes[0], groups.items()):
        for c in group:
            ok = c.runs["success"].astype(bool)
            t = np.sort(c.runs["time"][ok])
            n = max(1, len(c.runs["problem"]))
            label = c.label.replace(f" [{obs}]", "") + ("" if ok.any() else " (0 successes)")
            ax.plot(budgets, 100.0 * np.searchsorted(t, budgets, side="right") / n, color=colours[c.planner],
                    label=label)
        _log_seconds(ax, "x", np.array([2 * lo, hi / 2]))  # the axis spans lo .. hi
        ax.set_title(f"{obs} observation" if obs else "", fontsize=10)
        ax.set_xlabel("plan-time budget [s]")
        ax.set_ylabel("success within budget [% of problems]")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=1, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def pick_failures(cols: list[Column], n: int = 4) -> list[tuple[Column, int]]:
    """Up to ``n`` (column, row) failures with a trajectory, round-robin over columns, collisions first."""
    queues = []
    for c in cols:
        idx = np.flatnonzero(c.runs["solved"].astype(bool) & ~c.runs["success"].astype(bool))
        # collisions first, and one scene family after another
        kinds = c.runs["scene_kind"][idx]
        rank = np.array([np.sum(kinds[:k] == kinds[k]) for k in range(len(idx))])
        idx = idx[np.lexsort((rank, ~c.runs["collision"][idx].astype(bool)))]
        queues.append([(c, int(i)) for i in idx])
    out = []
    while len(out) < n and any(queues):
        for q in queues:
            if q and len(out) < n:
                out.append(q.pop(0))
    return out


def plot_failures(picks: list[tuple[Column, int]], path: str) -> None:
    """A few failures: the scene, the planned end-effector path, the arm at the first failing waypoint."""
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from datagen.robot.model import default_robot
    from datagen.store.dataset import open_dataset
    from datagen.store.picture import robot_triangles

    robot = default_robot()
    datasets = {}
    fig = plt.figure(figsize=(5 * len(picks), 5))
    for k, (col, i) in enumerate(picks):
        r = {key: v[i] for key, v in col.runs.items()}
        ds_path = col.setup.get("dataset", "")
        ds = datasets.setdefault(ds_path, open_dataset(ds_path))
        problem = ds.problem(int(r["problem"]))
        scene = ds.scene(problem.scene)
        q = decode_trajectory(r["trajectory"], int(r["n_waypoints"])).astype(float)
        ax = fig.add_subplot(1, len(picks), k + 1, projection="3d")
        mesh = scene.meshes()
        if len(mesh.faces):
            ax.add_collection3d(Poly3DCollection(mesh.vertices[mesh.faces], alpha=0.25, facecolor="tab:gray",
                                                 edgecolor="k", linewidths=0.1))
        ee = robot.fk(q)[:, robot.ee_index, :3, 3]
        ax.plot(*ee.T, "b-", lw=1.5, label="planned hand path")
        w = r["collision_waypoint"]
        at = q[min(len(q) - 1, int(np.ceil(w)))] if np.isfinite(w) else q[-1]
        ax.add_collection3d(Poly3DCollection(robot_triangles(robot, at), alpha=0.35, facecolor="tab:red",
                                             edgecolor="none"))
        ax.plot([], [], color="tab:red", lw=6, alpha=0.5, label="arm at failure")
        ax.scatter(*problem.goal_pose[:3], color="tab:green", s=40, label="goal")
        lo, hi = scene.bounds()
        lo, hi = np.minimum(lo, ee.min(0)), np.maximum(hi, ee.max(0))
        c, h = (lo + hi) / 2, max(0.3, float((hi - lo).max()) / 2)
        ax.set(xlim=(c[0] - h, c[0] + h), ylim=(c[1] - h, c[1] + h), zlim=(max(-0.05, c[2] - h), c[2] + h))
        where = f" at waypoint {w:.1f}" if np.isfinite(w) else ""
        ax.text2D(0.0, 1.0, f"{col.label}\nproblem {int(r['problem'])} ({r['scene_kind']}): {r['failure']}{where}",
                  transform=ax.transAxes, va="top", fontsize=8)
        ax.view_init(elev=25, azim=-140)  # from behind the robot, looking into the scene
        if k == 0:
            ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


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
            notes.append(f"problem-set tables of {path} skipped: it is not the dataset the runs were made on")
            continue
        out[path] = found
    return out


def write_report(folders: list[str], out: str, reference: str = "expert", overwrite: bool = True) -> list[str]:
    """Write ``report.md``, ``report.html``, the PNGs and the merged Planner Arena database into ``out``
    (plan-time ratios against the ``reference`` planner). The database is built under a temporary name
    and renamed into place once complete, so what it replaces is kept until then; it is ``results.sqlite``
    unless ``out`` is one of the input folders, whose results it would replace — then ``merged.sqlite``.
    No input is ever changed. Without ``overwrite`` an existing report or database in ``out`` is refused
    (:func:`check_report_target`) before anything is read."""
    import matplotlib

    matplotlib.use("Agg")
    folders = distinct_folders(folders)
    check_report_target(folders, out, overwrite)
    cols = load_columns(folders)
    name = merged_name(folders, out)
    merged, building = os.path.join(out, name), f".{name}.{os.getpid()}.tmp"
    try:
        with ResultsDB(out, building, wal=False) as db:
            for folder in folders:
                db.merge(os.path.join(folder, DB_NAME), tag=os.path.basename(os.path.normpath(folder)))
            db.conn.execute(f"CREATE TABLE IF NOT EXISTS {REPORT_STAMP} (made DATETIME, version VARCHAR(128))")
            db.conn.execute(f"INSERT INTO {REPORT_STAMP} VALUES (?, ?)", (now(), code_version()))
            db.conn.commit()
        os.replace(os.path.join(out, building), merged)
    except BaseException:
        for suffix in ("", "-journal", "-wal", "-shm"):
            with contextlib.suppress(OSError):
                os.remove(os.path.join(out, building) + suffix)
        raise
    for suffix in ("-wal", "-shm"):  # the replaced file's; they would be read as the new one's log
        with contextlib.suppress(FileNotFoundError):
            os.remove(merged + suffix)
    images, notes = ["plan_time.png", "success_vs_budget.png"], []
    plot_plan_time(cols, os.path.join(out, images[0]))
    plot_success_vs_budget(cols, os.path.join(out, images[1]))
    picks = pick_failures(cols)
    if picks and all(os.path.exists(c.setup.get("dataset", "")) for c, _ in picks):
        plot_failures(picks, os.path.join(out, "failures.png"))
        images.append("failures.png")
    elif picks:
        notes.append("failure pictures skipped: the dataset of the runs is not at its recorded path")
    notes.append(f"Planner Arena database: {name} (all experiments of {', '.join(folders)})")
    sets = labelled_sets(cols, notes)
    commit = git_commit()
    notes.append(f"report made by {code_version()}{f' (commit {commit})' if commit else ''} on {now()}")
    tt = tables(cols, reference, sets)
    paths = [os.path.join(out, "report.md"), os.path.join(out, "report.html")]
    with open(paths[0], "w") as fh:
        fh.write(markdown(tt, images, notes))
    with open(paths[1], "w") as fh:
        fh.write(html_page(tt, images, notes))
    return paths + [os.path.join(out, p) for p in images] + [merged]
