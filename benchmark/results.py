"""The results database: one SQLite file per output folder in OMPL's benchmark layout, so Planner Arena
opens it.

As in OMPL, an *experiment* is a problem set — here (dataset, split, observation, and the settings that
make runs comparable: views, timeout, seed, thresholds) — and its runs are those of many planners, one
``plannerConfigs`` row per configuration. Planner Arena plots every ``runs`` column after its three keys,
so ``runs`` holds measures only (BOOLEAN / REAL / ENUM, units in their names); what identifies or
describes a run — its problem, the problem's difficulty label, the plan's step and length, text and
bytes (failure reason, trajectory, phases) — is in ``run_details``, keyed by the run's id. A measure
that was not taken is NULL, as OMPL leaves it: a run that never called the planner (``no_view``) has no
plan time. ``enums`` names the ``status`` codes; ``sessions`` records each invocation that added runs
(versions, machine, ``--limit``, the dataset's hash). One run per (experiment, planner, problem),
checked under the file's write lock, makes resuming append-only.

Files of older layouts (one experiment per configuration; text, problem and step columns in ``runs``;
``penetration`` in metres; ``no_view`` runs timed 0 s) are read as if they were of this one, and
migrated in place when opened for writing (:class:`ResultsDB`), so they resume.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import sqlite3
import subprocess
from collections.abc import Iterator
from datetime import datetime, timezone

import numpy as np

DB_NAME = "results.sqlite"

# Every failure code a run can end with, in ENUM order ('' = success).
FAILURES = ("", "no_solution", "exception", "timeout", "crash", "wrong_shape", "nan", "bad_dt", "no_view",
            "collision", "self_collision", "joint_limits", "velocity", "acceleration", "jerk",
            "goal_translation", "goal_orientation", "too_long", "memory")  # new codes last: stored indices stay

# ``runs``: what Planner Arena plots, the headline first (measures only; NULL where not measured).
RUN_COLUMNS = {
    "success": "BOOLEAN",  # collision-free, within limits from rest to rest, goal within δ
    "success_loose": "BOOLEAN",  # same with δ'
    "solved": "BOOLEAN",  # OMPL's meaning: a solution by the planner's own account (a scorable trajectory)
    "time": "REAL",  # plan time [s] = wall time of plan() minus perception phases; NULL if plan() never ran
    "total_time": "REAL",  # wall time of plan() [s]; NULL if it never ran
    "translation_error_mm": "REAL",
    "orientation_error_deg": "REAL",
    "max_jerk": "REAL",  # rad/s³ as executed: at the planner's timing, from rest to rest
    "max_jerk_interior": "REAL",  # rad/s³ between the waypoints only
    "path_length_joint_rad": "REAL",  # sum of joint-space step norms
    "path_length_position_m": "REAL",  # panda_hand position path
    "path_length_orientation_rad": "REAL",  # sum of panda_hand rotation angles per step
    "motion_time": "REAL",  # (T - 1) · dt [s]
    "optimal_time": "REAL",  # toppra time-optimal duration [s] (velocity + acceleration limits)
    "collision": "BOOLEAN",  # ground truth found a world or self contact
    "penetration_mm": "REAL",  # deepest penetration at the first contact, as the ground-truth checker finds it
    "status": "ENUM",  # FAILURES index of `failure`
}
# ``run_details``: what identifies or describes a run, kept out of what Planner Arena plots.
DETAIL_COLUMNS = {
    "problem": "INTEGER",  # index in the dataset's problems
    "graph_planner": "BOOLEAN",  # the dataset's label: its expert needed the graph planner for this problem
    "collision_waypoint": "REAL",  # first failing (fractional) waypoint of the ground-truth check
    "n_waypoints": "INTEGER",
    "dt": "REAL",  # the plan's step [s]
    "failure": "VARCHAR(32)",  # reason code, '' on success
    "failure_detail": "TEXT",  # exception text, exit signal, which link hit what, ...
    "scene_kind": "VARCHAR(32)",
    "views": "VARCHAR(64)",  # JSON list of view indices given to the planner
    "phase_times": "TEXT",  # JSON of the planner's phases [s]
    "trajectory": "BLOB",  # float32, row-major n_waypoints × 7
}
# Failure codes given before the planner was called: such a run has no plan time (NULL, not 0 s).
UNTIMED = ("no_view",)
# Columns of older layouts and how this one holds them: name -> (new name, factor).
RENAMED = {"penetration": ("penetration_mm", 1000.0)}
COLUMNS = {**RUN_COLUMNS, **DETAIL_COLUMNS}  # a run's row
SESSION_COLUMNS = {"date": "DATETIME", "version": "VARCHAR(128)", "git_commit": "VARCHAR(64)",
                   "hostname": "VARCHAR(1024)", "cpuinfo": "TEXT", "problem_limit": "INTEGER",
                   "added": "INTEGER", "dataset_hash": "VARCHAR(64)",
                   "dataset_changed": "TEXT"}  # '' or what of the store's files changed during the session
# OMPL's experiment columns; Planner Arena shows the ones after them as experiment parameters.
EXPERIMENT_COLUMNS = ("name", "totaltime", "timelimit", "memorylimit", "runcount", "version", "hostname",
                      "cpuinfo", "date", "seed", "setup")
EXPERIMENT_EXTRA = {"observation": "VARCHAR(16)"}
# keys of an older layout's experiment setup that named its one planner
LEGACY_PLANNER_KEYS = ("planner", "planner_args")

_TABLES = f"""
CREATE TABLE IF NOT EXISTS experiments
  (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512), totaltime REAL, timelimit REAL,
   memorylimit REAL, runcount INTEGER, version VARCHAR(128), hostname VARCHAR(1024), cpuinfo TEXT,
   date DATETIME, seed INTEGER, setup TEXT, {", ".join(f"{k} {v}" for k, v in EXPERIMENT_EXTRA.items())});
CREATE TABLE IF NOT EXISTS plannerConfigs
  (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512) NOT NULL, settings TEXT);
CREATE TABLE IF NOT EXISTS enums
  (name VARCHAR(512), value INTEGER, description TEXT, PRIMARY KEY (name, value));
CREATE TABLE IF NOT EXISTS runs
  (id INTEGER PRIMARY KEY AUTOINCREMENT, experimentid INTEGER, plannerid INTEGER,
   {", ".join(f"{k} {v}" for k, v in RUN_COLUMNS.items())},
   FOREIGN KEY (experimentid) REFERENCES experiments(id) ON DELETE CASCADE,
   FOREIGN KEY (plannerid) REFERENCES plannerConfigs(id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS run_details
  (runid INTEGER PRIMARY KEY, {", ".join(f"{k} {v}" for k, v in DETAIL_COLUMNS.items())},
   FOREIGN KEY (runid) REFERENCES runs(id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS progress
  (runid INTEGER, time REAL, PRIMARY KEY (runid, time),
   FOREIGN KEY (runid) REFERENCES runs(id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS sessions
  (id INTEGER PRIMARY KEY AUTOINCREMENT, experimentid INTEGER, plannerid INTEGER,
   {", ".join(f"{k} {v}" for k, v in SESSION_COLUMNS.items())},
   FOREIGN KEY (experimentid) REFERENCES experiments(id) ON DELETE CASCADE,
   FOREIGN KEY (plannerid) REFERENCES plannerConfigs(id) ON DELETE CASCADE);
"""
# One row per key, whoever writes: two `seeder-bench run` on one folder share experiments, planners and runs
# (a run's problem is in run_details, so its uniqueness is checked under the write lock: ResultsDB._insert).
_INDEXES = ("CREATE INDEX IF NOT EXISTS runs_planner ON runs (experimentid, plannerid)",
            "CREATE INDEX IF NOT EXISTS run_details_problem ON run_details (problem)",
            "CREATE UNIQUE INDEX IF NOT EXISTS experiments_setup ON experiments (setup)",
            "CREATE UNIQUE INDEX IF NOT EXISTS planner_settings ON plannerConfigs (settings)")


def encode_trajectory(q: np.ndarray) -> bytes:
    """``(n, 7)`` -> float32 row-major bytes."""
    return np.ascontiguousarray(q, dtype=np.float32).tobytes()


def decode_trajectory(blob: bytes, n_waypoints: int) -> np.ndarray:
    """Inverse of :func:`encode_trajectory`: ``(n_waypoints, 7)`` float32."""
    return np.frombuffer(blob, dtype=np.float32).reshape(n_waypoints, 7)


def experiment_name(setup: dict) -> str:
    """An experiment's name from its setup: dataset file name, split, which problems where not all of the
    split (``--sets``, ``--sample``: its ``selection``) and observation."""
    path = setup.get("dataset") or ""
    dataset = os.path.basename(os.path.normpath(path)) if path else "(no dataset)"
    taken = selection_words(setup.get("selection") or {}, counts=False)
    return f"{dataset} {setup.get('split', '')}{' ' + taken if taken else ''} [{setup.get('observation', '')}]"


def selection_words(selection: dict, counts: bool = True) -> str:
    """Which problems an experiment took, in words: ``sets a, b · sample 6`` and, with ``counts``, how
    many of each set (``: a 2, b 4``); '' for the whole split."""
    words = " · ".join(([f"sets {', '.join(selection['sets'])}"] if selection.get("sets") else []) +
                       ([f"sample {selection['sample']}"] if selection.get("sample") is not None else []))
    taken = selection.get("taken") or {}
    if counts and taken:
        words += ": " + ", ".join(f"{k} {v}" for k, v in taken.items())
    return words


def experiment_setup(setup: dict) -> dict:
    """The experiment part of a setup (an older layout's setup also named its planner)."""
    return {k: v for k, v in setup.items() if k not in LEGACY_PLANNER_KEYS}


def machine() -> str:
    """CPU model and core count of this machine."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), model)
    except OSError:
        pass
    return f"{model} ×{os.cpu_count()}"


def git_commit() -> str:
    """The commit of the code that runs (``+dirty`` with local changes), '' outside a git checkout."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        head = subprocess.run(["git", "-C", here, "rev-parse", "--short=12", "HEAD"], capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return ""
        dirty = subprocess.run(["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return head.stdout.strip() + ("+dirty" if dirty else "")


def now() -> str:
    """The date and time, UTC, to the second."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def code_version() -> str:
    """This code's version as OMPL's ``version`` column has it: ``seeder X.Y.Z``."""
    from datagen import package_version

    return f"seeder {package_version()}"


class ResultsError(ValueError):
    """A results file or output folder that cannot be used: one line saying which and why."""


def check_folder(folder: str, flag: str = "--out") -> None:
    """Refuse, before any work, an output folder that cannot hold results: an empty name, a path that is
    not a folder, or one whose nearest existing parent is not a writable folder (``/dev/null/x``,
    ``/proc/1/foo``). Creates nothing."""
    if not folder or not folder.strip():
        raise ResultsError(f"{flag} must name a folder, got {folder!r}")
    if os.path.exists(folder):
        if not os.path.isdir(folder):
            raise ResultsError(f"{flag} {folder} exists and is not a folder")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise ResultsError(f"{flag} {folder} is not writable")
        return
    parent = os.path.dirname(os.path.abspath(folder))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ResultsError(f"{flag} {folder} cannot be made: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ResultsError(f"{flag} {folder} cannot be made: {parent} is not writable")


def _open_error(path: str, e: sqlite3.Error) -> ResultsError:
    why = (str(e).splitlines() or [type(e).__name__])[0]
    if "locked" in why or "busy" in why:
        return ResultsError(f"{path} is held by another process ({why}): try again when it is done")
    return ResultsError(f"{path} is not a results database ({why}): move it aside or pick another folder")


def _columns(conn: sqlite3.Connection, table: str) -> list[str]:
    return [r[1] for r in conn.execute(f"PRAGMA table_info({table})")]


def read_entries(path: str) -> list[dict]:
    """Every (experiment, planner) of the results file ``path``, read without writing, in the current
    layout whatever the file's: dicts with ``experiment`` (its row; ``setup`` the experiment's own part),
    ``name`` (the planner's), ``settings`` (``{"planner", "planner_args"}``), ``rows`` (the runs, dicts
    keyed by :data:`COLUMNS`, None where the file has no such column, by problem) and ``sessions``."""
    if os.path.isdir(path):
        raise ResultsError(f"{path} is a folder, not a results database")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no results file at {path}")
    try:
        return _read_entries(path)
    except sqlite3.DatabaseError as e:  # random bytes, a truncated file, another program's database
        raise _open_error(path, e) from None
    except (KeyError, TypeError, json.JSONDecodeError) as e:  # a database, but not laid out as ours
        raise ResultsError(f"{path} is not a results database of seeder-bench ({type(e).__name__}: {e})") from None


def _select(in_runs: set[str], in_details: set[str]) -> list[str]:
    """SQL expressions for :data:`COLUMNS` over ``runs r`` and ``run_details d`` of a file of any layout
    (whose tables have the columns ``in_runs`` and ``in_details``): a column where it is, an older name
    converted (:data:`RENAMED`), NULL where the file has none, and no plan time for an untimed run."""
    old = {new: (name, factor) for name, (new, factor) in RENAMED.items()}
    where = {c: f"d.{c}" if c in in_details else f"r.{c}" for c in in_runs | in_details}
    failure = where.get("failure", "NULL")
    out = []
    for c in COLUMNS:
        if c in where:
            e = where[c]
        elif c in old and old[c][0] in where:
            e = f"{where[old[c][0]]} * {old[c][1]!r}"
        else:
            e = "NULL"
        if c in ("time", "total_time"):  # older files timed them 0 s
            e = f"CASE WHEN {failure} IN ({', '.join(repr(f) for f in UNTIMED)}) THEN NULL ELSE {e} END"
        out.append(f"{e} AS {c}")
    return out


def _read_entries(path: str) -> list[dict]:
    # query_only, not mode=ro: a read-only connection cannot remove the -wal / -shm files it makes
    conn = sqlite3.connect(path)
    conn.row_factory = sqlite3.Row
    try:
        conn.execute("PRAGMA query_only = ON")
        in_runs, in_details = set(_columns(conn, "runs")), set(_columns(conn, "run_details"))
        join = " LEFT JOIN run_details d ON d.runid = r.id" if in_details else ""
        rows: dict[tuple[int, int], list[dict]] = {}
        for r in conn.execute(f"SELECT r.experimentid, r.plannerid, {', '.join(_select(in_runs, in_details))} "
                              f"FROM runs r{join} ORDER BY r.experimentid, r.plannerid, problem"):
            rows.setdefault((r[0], r[1]), []).append({c: r[i + 2] for i, c in enumerate(COLUMNS)})
        sessions: dict[tuple[int, int], list[dict]] = {}
        if _columns(conn, "sessions"):
            for s in conn.execute("SELECT * FROM sessions ORDER BY id"):
                sessions.setdefault((s["experimentid"], s["plannerid"]), []).append(dict(s))
        planners = {p["id"]: (p["name"], p["settings"])
                    for p in conn.execute("SELECT id, name, settings FROM plannerConfigs")}
        out = []
        for e in conn.execute("SELECT * FROM experiments ORDER BY id"):
            setup = json.loads(e["setup"] or "{}")
            for (eid, pid), runs in rows.items():
                if eid != e["id"]:
                    continue
                name, settings = planners[pid]
                if "planner" in setup:  # older layout: the experiment named its planner
                    settings = {"planner": setup["planner"], "planner_args": setup.get("planner_args", {})}
                else:
                    settings = json.loads(settings or "{}")
                experiment = {**dict(e), "setup": experiment_setup(setup)}
                experiment["observation"] = experiment.get("observation") or setup.get("observation", "")
                out.append({"experiment": experiment, "name": name, "settings": settings, "rows": runs,
                            "sessions": sessions.get((eid, pid), [])})
        return out
    finally:
        conn.close()


class ResultsDB:
    """The results file ``name`` of one output folder, opened for writing (created on first use; an
    older layout is migrated; ``wal``: see the journal mode below). Closed without an experiment in
    it, a file it created is removed again, with the folder if it made that too: a run that records
    nothing leaves nothing behind."""

    def __init__(self, folder: str, name: str = DB_NAME, wal: bool = True):
        check_folder(folder)
        self.folder, self.path = folder, os.path.join(folder, name)
        if os.path.isdir(self.path):
            raise ResultsError(f"{self.path} is a folder, not a results database")
        self.made_folder = not os.path.isdir(folder)
        os.makedirs(folder, exist_ok=True)
        self.made_file = not os.path.exists(self.path)
        self.conn = sqlite3.connect(self.path)
        try:
            self._open(wal)
        except sqlite3.DatabaseError as e:  # random bytes, a truncated file, another program's database
            self.conn.close()
            raise _open_error(self.path, e) from None

    def _open(self, wal: bool) -> None:
        self.conn.execute("PRAGMA foreign_keys = ON")
        # WAL + NORMAL: a commit per row survives a crash of this process without an fsync per row
        # (18 ms each on a slow disk); closing checkpoints the log back into the one file. A file to hand
        # over (``wal=False``) stays in the rollback journal: no -wal / -shm beside it whoever opens it.
        self.conn.execute(f"PRAGMA journal_mode = {'WAL' if wal else 'DELETE'}")
        self.conn.execute("PRAGMA synchronous = NORMAL")
        self.conn.executescript(_TABLES)
        with self._writing():  # a second process opening the same old file waits, then finds it migrated
            self._migrate()
            for index in _INDEXES:
                self.conn.execute(index)
            self.conn.executemany("INSERT OR IGNORE INTO enums VALUES ('status', ?, ?)",
                                  [(i, f or "success") for i, f in enumerate(FAILURES)])

    @contextlib.contextmanager
    def _writing(self) -> Iterator[None]:
        """One write transaction that holds the file's write lock from its start, so a look-up and the
        insert it decides on see every other process's commits and none slips in between (nested: the
        outer one's)."""
        if self.conn.in_transaction:
            yield
            return
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            yield
        except BaseException:
            self.conn.rollback()
            raise
        self.conn.commit()

    def _migrate(self) -> None:
        """Bring a file of an older layout to this one: new columns added, renamed ones converted
        (:data:`RENAMED`), identifiers and text moved to ``run_details``, untimed runs' times NULL, one
        experiment per problem set instead of one per planner."""
        c = self.conn
        for table, wanted in (("runs", RUN_COLUMNS), ("run_details", DETAIL_COLUMNS),
                              ("experiments", EXPERIMENT_EXTRA), ("sessions", SESSION_COLUMNS)):
            have = set(_columns(c, table))
            for col, sql_type in wanted.items():
                if col not in have:
                    c.execute(f"ALTER TABLE {table} ADD COLUMN {col} {sql_type}")
        # indexes of older layouts on columns that move: (experimentid, problem), (experimentid, plannerid, problem)
        for index in ("runs_problem", "runs_planner_problem"):
            c.execute(f"DROP INDEX IF EXISTS {index}")
        for name, (new, factor) in RENAMED.items():
            if name in _columns(c, "runs"):
                c.execute(f"UPDATE runs SET {new} = {name} * ? WHERE {new} IS NULL", (factor,))
                c.execute(f"ALTER TABLE runs DROP COLUMN {name}")
        moved = [col for col in DETAIL_COLUMNS if col in _columns(c, "runs")]
        if moved:  # into the run's details row, made where the file had none
            c.execute(f"INSERT INTO run_details (runid, {', '.join(moved)}) SELECT id, {', '.join(moved)} FROM runs "
                      f"WHERE true ON CONFLICT (runid) DO UPDATE SET "
                      + ", ".join(f"{col} = excluded.{col}" for col in moved))
            for col in moved:
                c.execute(f"ALTER TABLE runs DROP COLUMN {col}")
        c.execute(f"UPDATE runs SET time = NULL, total_time = NULL WHERE status IN "
                  f"({', '.join(str(FAILURES.index(f)) for f in UNTIMED)})")
        c.row_factory = sqlite3.Row
        legacy = [dict(e) for e in c.execute("SELECT * FROM experiments ORDER BY id")
                  if "planner" in json.loads(e["setup"] or "{}")]
        c.row_factory = None
        for e in legacy:
            setup = json.loads(e["setup"])
            settings = {"planner": setup["planner"], "planner_args": setup.get("planner_args", {})}
            pids = c.execute("SELECT DISTINCT plannerid FROM runs WHERE experimentid = ?", (e["id"],)).fetchall()
            for (pid,) in pids:
                c.execute("UPDATE plannerConfigs SET settings = ? WHERE id = ?", (_settings_text(settings), pid))
            own = experiment_setup(setup)
            target = self.experiment_id(experiment_name(own), own, e["timelimit"], e["seed"],
                                        own.get("observation", ""), origin=e)
            c.execute("UPDATE runs SET experimentid = ? WHERE experimentid = ?", (target, e["id"]))
            c.execute("UPDATE sessions SET experimentid = ? WHERE experimentid = ?", (target, e["id"]))
            c.execute("UPDATE experiments SET totaltime = totaltime + ?, runcount = runcount + ? WHERE id = ?",
                      (e["totaltime"] or 0, e["runcount"] or 0, target))
            c.execute("DELETE FROM experiments WHERE id = ?", (e["id"],))
        self._merge_duplicates()

    def _merge_duplicates(self) -> None:
        """Experiments of one setup, or planners of one configuration, written twice (by concurrent runs,
        before the unique indexes existed): each merged into its first row, a problem's first run kept."""
        c, merged = self.conn, False
        for table, key, ref in (("experiments", "setup", "experimentid"), ("plannerConfigs", "settings", "plannerid")):
            for dup, keep in c.execute(f"SELECT id, (SELECT MIN(id) FROM {table} f WHERE f.{key} = t.{key}) "
                                       f"FROM {table} t").fetchall():
                if keep is None or dup == keep:
                    continue
                for child in ("runs", "sessions"):
                    c.execute(f"UPDATE {child} SET {ref} = ? WHERE {ref} = ?", (keep, dup))
                if table == "experiments":
                    c.execute("UPDATE experiments SET totaltime = totaltime + (SELECT totaltime FROM experiments "
                              "WHERE id = ?) WHERE id = ?", (dup, keep))
                c.execute(f"DELETE FROM {table} WHERE id = ?", (dup,))
                merged = True
        if merged:  # the runs that came twice: a problem's first kept (details go with their run)
            c.execute("DELETE FROM runs WHERE id IN (SELECT r.id FROM runs r JOIN run_details d ON d.runid = r.id "
                      "WHERE EXISTS (SELECT 1 FROM runs o JOIN run_details e ON e.runid = o.id WHERE "
                      "o.experimentid = r.experimentid AND o.plannerid = r.plannerid AND e.problem = d.problem "
                      "AND o.id < r.id))")
            c.execute("UPDATE experiments SET runcount = "
                      "(SELECT count(*) FROM runs WHERE experimentid = experiments.id)")

    def close(self) -> None:
        empty = self.conn.execute("SELECT count(*) FROM experiments").fetchone()[0] == 0
        self.conn.close()
        if empty and self.made_file:
            for suffix in ("", "-wal", "-shm"):
                if os.path.exists(self.path + suffix):
                    os.remove(self.path + suffix)
            if self.made_folder and not os.listdir(self.folder):
                os.rmdir(self.folder)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def planner_id(self, name: str, settings: dict, create: bool = True, rename: bool = False) -> int | None:
        """Id of the planner configuration ``settings`` (``{"planner", "planner_args"}``), added as
        ``name`` if new (None when not there and not ``create``); ``rename`` gives an existing one ``name``."""
        text = _settings_text(settings)
        with self._writing():
            row = self.conn.execute("SELECT id, name FROM plannerConfigs WHERE settings = ?", (text,)).fetchone()
            if row:
                if rename and row[1] != name:
                    self.conn.execute("UPDATE plannerConfigs SET name = ? WHERE id = ?", (name, row[0]))
                return row[0]
            if not create:
                return None
            return self.conn.execute("INSERT INTO plannerConfigs (name, settings) VALUES (?, ?)",
                                     (name, text)).lastrowid

    def experiment_id(self, name: str, setup: dict, timelimit: float, seed: int, observation: str,
                      create: bool = True, origin: dict | None = None) -> int | None:
        """Id of the experiment with this ``setup``: the existing one when the same problem set is run
        again (resume, or another planner), else a new row (None when not there and not ``create``) with
        this code's version, this machine and now — or those of ``origin``, an experiments row copied.
        A new experiment whose name another setup already has is told apart by what differs."""
        text = json.dumps(setup, sort_keys=True, default=str)
        made = {"version": code_version(), "hostname": platform.node(), "cpuinfo": machine(), "date": now(),
                **{k: v for k, v in (origin or {}).items() if k in ("version", "hostname", "cpuinfo", "date")}}
        with self._writing():
            row = self.conn.execute("SELECT id FROM experiments WHERE setup = ?", (text,)).fetchone()
            if row or not create:
                return row[0] if row else None
            clash = self.conn.execute("SELECT setup FROM experiments WHERE name = ?", (name,)).fetchone()
            if clash:
                theirs = json.loads(clash[0] or "{}")
                name += " (" + ", ".join(
                    f"{k}={selection_words(setup[k]) or 'the whole split' if k == 'selection' else setup[k]}"
                    for k in sorted(setup) if theirs.get(k) != setup[k]) + ")"
            return self.conn.execute(
                f"INSERT INTO experiments ({', '.join(EXPERIMENT_COLUMNS)}, observation) "
                f"VALUES (?, 0, ?, 0, 0, ?, ?, ?, ?, ?, ?, ?)",
                (name, timelimit, made["version"], made["hostname"], made["cpuinfo"], made["date"], seed, text,
                 observation)).lastrowid

    def drop_runs(self, experiment_id: int, planner_id: int) -> None:
        """Forget one planner's runs in an experiment (``run --overwrite``)."""
        n = self.conn.execute("DELETE FROM runs WHERE experimentid = ? AND plannerid = ?",
                              (experiment_id, planner_id)).rowcount
        self.conn.execute("UPDATE experiments SET runcount = runcount - ? WHERE id = ?", (n, experiment_id))
        self.conn.commit()

    def done(self, experiment_id: int | None, planner_id: int | None) -> set[int]:
        """Problems already recorded for this planner in this experiment."""
        return {r[0] for r in self.conn.execute("SELECT d.problem FROM runs r JOIN run_details d ON d.runid = r.id "
                                                "WHERE r.experimentid = ? AND r.plannerid = ?",
                                                (experiment_id, planner_id))}

    def add_run(self, experiment_id: int, planner_id: int, row: dict) -> bool:
        """Append one problem's row (keys from :data:`COLUMNS`; ``status`` is derived from ``failure``).
        False, and nothing written, when the problem already has a row here (another process running
        the same planner on the same folder recorded it first)."""
        with self._writing():
            added = self._insert(experiment_id, planner_id, {**row, "status": FAILURES.index(row.get("failure", ""))})
            if added:
                self.conn.execute("UPDATE experiments SET runcount = runcount + 1 WHERE id = ?", (experiment_id,))
        return added

    def _insert(self, experiment_id: int, planner_id: int, row: dict) -> bool:
        """Insert one run and its details unless (experiment, planner, problem) has one; whether it did.
        Called inside a write transaction (or on a file no other process writes), so no run of the same
        key slips in between the look-up and the insert."""
        unknown = set(row) - set(COLUMNS)
        if unknown:
            raise KeyError(f"unknown run columns: {sorted(unknown)}")
        if self.conn.execute("SELECT 1 FROM runs r JOIN run_details d ON d.runid = r.id WHERE r.experimentid = ? "
                             "AND r.plannerid = ? AND d.problem = ?",
                             (experiment_id, planner_id, row.get("problem"))).fetchone():
            return False
        runs = {k: v for k, v in row.items() if k in RUN_COLUMNS}
        cols = ["experimentid", "plannerid", *runs]
        cur = self.conn.execute(f"INSERT INTO runs ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                                (experiment_id, planner_id, *runs.values()))
        details = {k: v for k, v in row.items() if k in DETAIL_COLUMNS}
        self.conn.execute(f"INSERT INTO run_details (runid, {', '.join(details)}) "
                          f"VALUES (?, {', '.join('?' * len(details))})", (cur.lastrowid, *details.values()))
        return True

    def add_time(self, experiment_id: int, seconds: float) -> None:
        """Accumulate the experiment's wall time (Planner Arena's ``totaltime``)."""
        self.conn.execute("UPDATE experiments SET totaltime = totaltime + ? WHERE id = ?", (seconds, experiment_id))
        self.conn.commit()

    def add_session(self, experiment_id: int, planner_id: int, added: int, problem_limit: int | None,
                    dataset_hash: str, dataset_changed: str = "") -> None:
        """Record that this invocation added ``added`` runs: when, with which code, on which machine, and
        ``dataset_changed``, what of the dataset's files changed while it ran ('' for nothing)."""
        self._session(experiment_id, planner_id, {
            "date": now(), "version": code_version(), "git_commit": git_commit(), "hostname": platform.node(),
            "cpuinfo": machine(), "problem_limit": problem_limit, "added": added, "dataset_hash": dataset_hash,
            "dataset_changed": dataset_changed})
        self.conn.commit()

    def _session(self, experiment_id: int, planner_id: int, values: dict) -> None:
        values = {k: values.get(k) for k in SESSION_COLUMNS}
        self.conn.execute(f"INSERT INTO sessions (experimentid, plannerid, {', '.join(values)}) "
                          f"VALUES (?, ?, {', '.join('?' * len(values))})",
                          (experiment_id, planner_id, *values.values()))

    def dataset_hashes(self, experiment_id: int | None) -> set[str]:
        """The dataset hashes earlier sessions of an experiment recorded."""
        return {h for (h,) in self.conn.execute("SELECT dataset_hash FROM sessions WHERE experimentid = ?",
                                                (experiment_id,)) if h}

    def merge(self, other_path: str, tag: str) -> None:
        """Append every experiment of the results file ``other_path`` (any layout). A planner joins the
        experiment of the same setup here unless it already has runs in it; then its runs form an
        experiment of their own, its name marked with ``tag`` (e.g. the source folder)."""
        for entry in read_entries(other_path):
            e = entry["experiment"]
            pid = self.planner_id(entry["name"], entry["settings"])
            eid = self.experiment_id(e["name"], e["setup"], e["timelimit"], e["seed"], e["observation"], origin=e)
            if self.done(eid, pid):  # the same planner on the same problems from another folder: kept apart
                eid = self.experiment_id(f"{e['name']} ({tag})", {**e["setup"], "source": tag}, e["timelimit"],
                                         e["seed"], e["observation"], origin=e)
            added = sum(self._insert(eid, pid, row) for row in entry["rows"])
            for s in entry["sessions"]:
                self._session(eid, pid, s)
            self.conn.execute("UPDATE experiments SET runcount = runcount + ?, totaltime = totaltime + ? WHERE id = ?",
                              (added, e["totaltime"] or 0, eid))
        self.conn.commit()


def _settings_text(settings: dict) -> str:
    return json.dumps(settings, sort_keys=True, default=str)
