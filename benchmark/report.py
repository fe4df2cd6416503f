"""The report: result folders -> ``report.md`` and ``report.html`` (the tables of :mod:`benchmark.tables`:
a section per dataset, split and observation with the planners as rows, then provenance), the figures of
:mod:`benchmark.plots`, and one merged Planner Arena database of every folder's experiments.
"""

from __future__ import annotations

import contextlib
import html
import os

from benchmark.columns import distinct_folders, load_columns
from benchmark.plots import pick_failures, plot_failures, plot_plan_time, plot_success_vs_budget
from benchmark.results import DB_NAME, ResultsDB, ResultsError, check_folder, code_version, git_commit, now
from benchmark.tables import Section, labelled_sets, sections, set_names

MERGED_BESIDE_INPUT = "merged.sqlite"  # the merged database's name where the report folder is an input
# A table only a report's merged database has: how a report folder's own database is told from a run's
# results (which `report --out` must never replace without --overwrite).
REPORT_STAMP = "seeder_report"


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


def markdown(parts: list[Section], images: list[str], notes: list[str]) -> str:
    out = ["# seeder-bench report", ""]
    for heading, tables in parts:
        out += [f"## {heading}", ""]
        for t in tables:
            out += [f"### {t.title}", ""] + ([f"*{t.note}*", ""] if t.note else [])
            out += ["| " + " | ".join(t.header) + " |", "|" + "---|" * len(t.header)]
            out += ["| " + " | ".join(r) + " |" for r in t.rows] + [""]
    out += [f"![{os.path.splitext(p)[0]}]({p})" for p in images]
    out += [""] + [f"- {n}" for n in notes]
    return "\n".join(out) + "\n"


def html_page(parts: list[Section], images: list[str], notes: list[str]) -> str:
    esc = html.escape
    body = ["<h1>seeder-bench report</h1>"]
    for heading, tables in parts:
        body.append(f"<h2>{esc(heading)}</h2>")
        for t in tables:
            body.append(f"<h3>{esc(t.title)}</h3>" + (f"<p><em>{esc(t.note)}</em></p>" if t.note else ""))
            body.append("<table><tr>" + "".join(f"<th>{esc(h)}</th>" for h in t.header) + "</tr>")
            body += ["<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in t.rows]
            body.append("</table>")
    body += [f'<p><img src="{esc(p)}" alt="{esc(p)}"></p>' for p in images]
    body += ["<ul>"] + [f"<li>{esc(n)}</li>" for n in notes] + ["</ul>"]
    style = ("body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}td:first-child{text-align:left}"
             "img{max-width:100%}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>seeder-bench report</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n")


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
    sets = labelled_sets(cols, notes)
    drawable = [c for c in cols if os.path.exists(c.setup.get("dataset") or "")]
    picks = pick_failures(drawable)
    if picks:
        plot_failures(picks, os.path.join(out, "failures.png"),
                      lambda c, i: str(set_names(c, sets.get(c.group[0]))[i]))
        images.append("failures.png")
    if pick_failures([c for c in cols if c not in drawable], 1):
        notes.append("failed plans of runs whose dataset is not at its recorded path are not drawn")
    notes.append(f"Planner Arena database: {name} (all experiments of {', '.join(folders)})")
    commit = git_commit()
    notes.append(f"report made by {code_version()}{f' (commit {commit})' if commit else ''} on {now()}")
    tt = sections(cols, reference, sets)
    paths = [os.path.join(out, "report.md"), os.path.join(out, "report.html")]
    with open(paths[0], "w") as fh:
        fh.write(markdown(tt, images, notes))
    with open(paths[1], "w") as fh:
        fh.write(html_page(tt, images, notes))
    return paths + [os.path.join(out, p) for p in images] + [merged]
