"""The report: result folders -> the paper's table (one column per planner/config), splits by scene
family and difficulty, failure reasons, plots, and one merged Planner Arena database.

Metrics other than success rates are means over successful problems, as in the paper; plan-time
quantiles are over successes too. The success-vs-budget plot counts all problems.
"""

from __future__ import annotations

import html
import json
import os
import re
from dataclasses import dataclass

import numpy as np

from benchmark.results import DB_NAME, RUN_COLUMNS, ResultsDB, decode_trajectory

DIFFICULTY = {False: "linear seeds suffice", True: "needed the graph planner"}


@dataclass(frozen=True)
class Column:
    """One experiment: its ``label`` in the report, ``setup`` (the run spec), and ``runs`` as arrays
    keyed by column name (``(n,)`` each; object arrays for text and blobs)."""

    label: str
    setup: dict
    runs: dict[str, np.ndarray]
    folder: str


def load_columns(folders: list[str]) -> list[Column]:
    """Every experiment of every folder's results file, labelled by name (and folder where names repeat)."""
    import sqlite3

    found = []
    for folder in folders:
        path = os.path.join(folder, DB_NAME)
        if not os.path.exists(path):
            raise FileNotFoundError(f"no {DB_NAME} in {folder}")
        conn = sqlite3.connect(path)
        try:
            for eid, name, setup in conn.execute("SELECT id, name, setup FROM experiments ORDER BY id"):
                rows = conn.execute(f"SELECT {', '.join(RUN_COLUMNS)} FROM runs WHERE experimentid = ? "
                                    "ORDER BY problem", (eid,)).fetchall()
                runs = {c: _column([r[i] for r in rows], RUN_COLUMNS[c]) for i, c in enumerate(RUN_COLUMNS)}
                found.append((name, json.loads(setup or "{}"), runs, folder))
        finally:
            conn.close()
    if not found:
        raise ValueError(f"no experiments in {', '.join(folders)}")
    names = [f[0] for f in found]
    return [Column(name if names.count(name) == 1 else f"{name} ({os.path.basename(os.path.normpath(folder))})",
                   setup, runs, folder) for name, setup, runs, folder in found]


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
            "total_time": mean("total_time"), "max_jerk": mean("max_jerk"), "motion_time": mean("motion_time"),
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
    ("max_jerk", "jerk (max over steps, joints) rad/s³", "{:.1f}"),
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
    return None if lin is None else lin.runs["problem"][lin.runs["failure"] == "collision"]


def _difficulty_masks(x: Column, hard: np.ndarray | None) -> list[np.ndarray]:
    """Masks of ``x``'s runs: all problems, those that needed the graph planner, those in ``hard``."""
    return [np.ones(len(x.runs["problem"]), bool), x.runs["graph_planner"] == 1,
            np.isin(x.runs["problem"], [] if hard is None else hard)]


def speedups(cols: list[Column], reference: str = "expert") -> tuple[str, list[str], list[list[str]]] | None:
    """The paper's speed claim as a table: the ``reference`` planner's plan time (its plain configuration,
    same observation and dataset) divided by each other column's, at the mean, p75 and p98 over each
    one's successes, on all problems, on those that needed the graph planner and on those whose straight
    line collides (:func:`hard_problems`); None without a reference."""
    keys = ("time", "time_p75", "time_p98")
    rows = []
    for c in cols:
        ref = _peer(cols, c, reference)
        if ref is None or ref is c:
            continue
        hard = hard_problems(cols, c)
        cells = []
        for ma, mb in zip(_difficulty_masks(ref, hard), _difficulty_masks(c, hard)):
            a, b = summary(subset(ref.runs, ma)), summary(subset(c.runs, mb))
            ratios = [a[k] / b[k] if b[k] > 0 else float("nan") for k in keys]
            cells += [f"×{r:.2f}" if np.isfinite(r) else "–" for r in ratios]
        rows.append([c.label] + cells)
    if not rows:
        return None
    header = ["planner", "mean", "p75", "p98", "mean (needed the graph planner)", "p75 (graph)", "p98 (graph)",
              "mean (straight line collides)", "p75 (line collides)", "p98 (line collides)"]
    return (f"Plan time against {reference}: {reference}'s ÷ the planner's (> 1: faster; over each one's successes)",
            header, rows)


def tables(cols: list[Column], reference: str = "expert") -> list[tuple[str, list[str], list[list[str]]]]:
    """``(title, header, rows)`` of every table in the report (``reference``: see :func:`speedups`)."""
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
    return out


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


def plot_plan_time(cols: list[Column], path: str) -> None:
    """Plan-time quantile bars per planner (the paper's Fig. 2), over successful problems: horizontal
    bars so planner names stay readable, one panel per observation."""
    import matplotlib.pyplot as plt

    keys = [("time", "mean"), ("time_median", "median"), ("time_p75", "p75"), ("time_p98", "p98")]
    groups = _by_observation(cols)
    tallest = max(len(g) for g in groups.values())
    fig, axes = plt.subplots(1, len(groups), figsize=(7.5 * len(groups), 1.5 + 0.42 * tallest), squeeze=False)
    width = 0.8 / len(keys)
    for ax, (obs, group) in zip(axes[0], groups.items()):
        sums = [summary(c.runs) for c in group]
        y = np.arange(len(group))[::-1]  # first planner on top
        for k, (key, name) in enumerate(keys):
            ax.barh(y - (k - (len(keys) - 1) / 2) * width, [s[key] for s in sums], width, label=name)
        ax.set_yticks(y, [c.label.replace(f" [{obs}]", "") for c in group], fontsize=7)
        ax.set_xscale("log")
        ax.set_xlabel("plan time [s] (successful problems)")
        ax.set_title(f"{obs} observation" if obs else "", fontsize=10)
        ax.grid(axis="x", alpha=0.3)
        ax.legend(fontsize=7, ncols=len(keys), loc="lower center", bbox_to_anchor=(0.5, 1.04), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_success_vs_budget(cols: list[Column], path: str) -> None:
    """Share of all problems solved successfully within a plan-time budget, one panel per observation
    (the legend below each panel, so long planner names and many runs stay readable)."""
    import matplotlib.pyplot as plt

    times = np.concatenate([c.runs["time"][c.runs["success"].astype(bool)] for c in cols])
    lo = max(1e-4, np.nanmin(times) / 2) if len(times) else 1e-3
    hi = max(lo * 10, np.nanmax(times) * 1.5) if len(times) else 1.0
    budgets = np.geomspace(lo, hi, 200)
    groups = _by_observation(cols)
    tallest = max(len(g) for g in groups.values())
    fig, axes = plt.subplots(1, len(groups), figsize=(6.5 * len(groups), 4.0 + 0.16 * tallest), squeeze=False)
    styles = ["-", "--", ":", "-."]
    for ax, (obs, group) in zip(axes[0], groups.items()):
        for i, c in enumerate(group):
            ok = c.runs["success"].astype(bool)
            t = np.sort(c.runs["time"][ok])
            n = max(1, len(c.runs["problem"]))
            ax.plot(budgets, 100.0 * np.searchsorted(t, budgets, side="right") / n, styles[i // 10 % 4],
                    label=c.label.replace(f" [{obs}]", ""))
        ax.set_xscale("log")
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

    from datagen.dataset import open_dataset
    from datagen.picture import robot_triangles
    from datagen.robot import default_robot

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


def write_report(folders: list[str], out: str, reference: str = "expert") -> list[str]:
    """Write ``report.md``, ``report.html``, the PNGs and the merged ``results.sqlite`` into ``out``
    (plan-time ratios against the ``reference`` planner)."""
    import matplotlib

    matplotlib.use("Agg")
    cols = load_columns(folders)
    os.makedirs(out, exist_ok=True)
    merged = os.path.join(out, DB_NAME)
    if os.path.exists(merged):
        os.remove(merged)
    with ResultsDB(out) as db:
        for folder in folders:
            db.merge(os.path.join(folder, DB_NAME))
    images, notes = ["plan_time.png", "success_vs_budget.png"], []
    plot_plan_time(cols, os.path.join(out, images[0]))
    plot_success_vs_budget(cols, os.path.join(out, images[1]))
    picks = pick_failures(cols)
    if picks and all(os.path.exists(c.setup.get("dataset", "")) for c, _ in picks):
        plot_failures(picks, os.path.join(out, "failures.png"))
        images.append("failures.png")
    elif picks:
        notes.append("failure pictures skipped: the dataset of the runs is not at its recorded path")
    notes.append(f"Planner Arena database: {DB_NAME} (all experiments of {', '.join(folders)})")
    tt = tables(cols, reference)
    paths = [os.path.join(out, "report.md"), os.path.join(out, "report.html")]
    with open(paths[0], "w") as fh:
        fh.write(markdown(tt, images, notes))
    with open(paths[1], "w") as fh:
        fh.write(html_page(tt, images, notes))
    return paths + [os.path.join(out, p) for p in images] + [merged]
