"""The results database: one SQLite file per output folder in Planner Arena's layout.

Tables ``experiments`` and ``plannerConfigs`` are Planner Arena's own; ``runs`` keeps its
``experimentid`` / ``plannerid`` keys and adds one row per (experiment, problem) with our metrics,
declared as BOOLEAN / REAL / INTEGER / ENUM so Planner Arena plots them; ``enums`` names the
``status`` codes. A unique index on (experimentid, problem) makes resuming append-only.
"""

from __future__ import annotations

import json
import os
import platform
import sqlite3
from datetime import datetime, timezone

import numpy as np

DB_NAME = "results.sqlite"

# Every failure code a run can end with, in ENUM order ('' = success).
FAILURES = ("", "no_solution", "exception", "timeout", "crash", "wrong_shape", "nan", "bad_dt", "no_view",
            "collision", "self_collision", "joint_limits", "velocity", "acceleration", "jerk",
            "goal_translation", "goal_orientation")

RUN_COLUMNS = {
    "problem": "INTEGER",  # index in the dataset's problems
    "solved": "BOOLEAN",  # the planner returned a scorable trajectory
    "success": "BOOLEAN",  # collision-free, within limits, goal within δ
    "success_loose": "BOOLEAN",  # same with δ'
    "time": "REAL",  # plan time [s] = wall time of plan() minus perception phases
    "total_time": "REAL",  # wall time of plan() [s]
    "translation_error_mm": "REAL",
    "orientation_error_deg": "REAL",
    "max_jerk": "REAL",  # rad/s³ at the planner's timing
    "motion_time": "REAL",  # (T - 1) · dt [s]
    "optimal_time": "REAL",  # toppra time-optimal duration [s] (velocity + acceleration limits)
    "collision": "BOOLEAN",  # ground truth found a world or self contact
    "collision_waypoint": "REAL",  # first failing (fractional) waypoint of the ground-truth check
    "penetration": "REAL",  # m, as the ground-truth checker reports it
    "failure": "VARCHAR(32)",  # reason code, '' on success
    "failure_detail": "TEXT",  # exception text, exit signal, ...
    "status": "ENUM",  # FAILURES index of `failure`
    "scene_kind": "VARCHAR(32)",
    "graph_planner": "BOOLEAN",  # difficulty: the expert needed the graph planner for this problem
    "views": "VARCHAR(64)",  # JSON list of view indices given to the planner
    "phase_times": "TEXT",  # JSON of the planner's phases [s]
    "trajectory": "BLOB",  # float32, row-major n_waypoints × 7
    "n_waypoints": "INTEGER",
    "dt": "REAL",
}

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS experiments
  (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512), totaltime REAL, timelimit REAL,
   memorylimit REAL, runcount INTEGER, version VARCHAR(128), hostname VARCHAR(1024), cpuinfo TEXT,
   date DATETIME, seed INTEGER, setup TEXT);
CREATE TABLE IF NOT EXISTS plannerConfigs
  (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512) NOT NULL, settings TEXT);
CREATE TABLE IF NOT EXISTS enums
  (name VARCHAR(512), value INTEGER, description TEXT, PRIMARY KEY (name, value));
CREATE TABLE IF NOT EXISTS runs
  (id INTEGER PRIMARY KEY AUTOINCREMENT, experimentid INTEGER, plannerid INTEGER,
   {", ".join(f"{k} {v}" for k, v in RUN_COLUMNS.items())},
   FOREIGN KEY (experimentid) REFERENCES experiments(id) ON DELETE CASCADE,
   FOREIGN KEY (plannerid) REFERENCES plannerConfigs(id) ON DELETE CASCADE);
CREATE UNIQUE INDEX IF NOT EXISTS runs_problem ON runs (experimentid, problem);
CREATE TABLE IF NOT EXISTS progress
  (runid INTEGER, time REAL, PRIMARY KEY (runid, time),
   FOREIGN KEY (runid) REFERENCES runs(id) ON DELETE CASCADE);
"""


def encode_trajectory(q: np.ndarray) -> bytes:
    """``(n, 7)`` -> float32 row-major bytes."""
    return np.ascontiguousarray(q, dtype=np.float32).tobytes()


def decode_trajectory(blob: bytes, n_waypoints: int) -> np.ndarray:
    """Inverse of :func:`encode_trajectory`: ``(n_waypoints, 7)`` float32."""
    return np.frombuffer(blob, dtype=np.float32).reshape(n_waypoints, 7)


class ResultsDB:
    """The results file of one output folder (created on first use)."""

    def __init__(self, folder: str):
        os.makedirs(folder, exist_ok=True)
        self.path = os.path.join(folder, DB_NAME)
        self.conn = sqlite3.connect(self.path)
        self.conn.execute("PRAGMA foreign_keys = ON")
        # WAL + NORMAL: a commit per row survives a crash of this process without an fsync per row
        # (18 ms each on a slow disk); closing checkpoints the log back into the one file.
        self.conn.execute("PRAGMA journal_mode = WAL")
        self.conn.execute("PRAGMA synchronous = NORMAL")
        self.conn.executescript(_SCHEMA)
        self.conn.executemany("INSERT OR IGNORE INTO enums VALUES ('status', ?, ?)",
                              [(i, f or "success") for i, f in enumerate(FAILURES)])
        self.conn.commit()

    def close(self) -> None:
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def planner_id(self, name: str, settings: dict) -> int:
        """Id of the planner config ``name`` with ``settings``, added if new."""
        text = json.dumps(settings, sort_keys=True, default=str)
        row = self.conn.execute("SELECT id FROM plannerConfigs WHERE name = ? AND settings = ?",
                                (name, text)).fetchone()
        if row:
            return row[0]
        cur = self.conn.execute("INSERT INTO plannerConfigs (name, settings) VALUES (?, ?)", (name, text))
        self.conn.commit()
        return cur.lastrowid

    def experiment_id(self, name: str, setup: dict, timelimit: float, seed: int, version: str = "") -> int:
        """Id of the experiment with this ``name`` and ``setup``: the existing one when the same run is
        repeated (resume), else a new row."""
        text = json.dumps(setup, sort_keys=True, default=str)
        row = self.conn.execute("SELECT id FROM experiments WHERE name = ? AND setup = ?", (name, text)).fetchone()
        if row:
            return row[0]
        cur = self.conn.execute(
            "INSERT INTO experiments (name, totaltime, timelimit, memorylimit, runcount, version, hostname,"
            " cpuinfo, date, seed, setup) VALUES (?, 0, ?, 0, 0, ?, ?, ?, ?, ?, ?)",
            (name, timelimit, version, platform.node(), f"{platform.processor()} x{os.cpu_count()}",
             datetime.now(timezone.utc).isoformat(timespec="seconds"), seed, text))
        self.conn.commit()
        return cur.lastrowid

    def drop_runs(self, experiment_id: int) -> None:
        """Forget every run of an experiment (``run --overwrite``)."""
        self.conn.execute("DELETE FROM runs WHERE experimentid = ?", (experiment_id,))
        self.conn.execute("UPDATE experiments SET runcount = 0, totaltime = 0 WHERE id = ?", (experiment_id,))
        self.conn.commit()

    def done(self, experiment_id: int) -> set[int]:
        """Problems already recorded in this experiment."""
        return {r[0] for r in self.conn.execute("SELECT problem FROM runs WHERE experimentid = ?",
                                                (experiment_id,))}

    def add_run(self, experiment_id: int, planner_id: int, row: dict) -> None:
        """Append one problem's row (keys from RUN_COLUMNS; ``status`` is derived from ``failure``)."""
        unknown = set(row) - set(RUN_COLUMNS)
        if unknown:
            raise KeyError(f"unknown run columns: {sorted(unknown)}")
        row = {**row, "status": FAILURES.index(row.get("failure", ""))}
        cols = ["experimentid", "plannerid", *row]
        self.conn.execute(f"INSERT INTO runs ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                          (experiment_id, planner_id, *row.values()))
        self.conn.execute("UPDATE experiments SET runcount = runcount + 1 WHERE id = ?", (experiment_id,))
        self.conn.commit()

    def add_time(self, experiment_id: int, seconds: float) -> None:
        """Accumulate the experiment's wall time (Planner Arena's ``totaltime``)."""
        self.conn.execute("UPDATE experiments SET totaltime = totaltime + ? WHERE id = ?", (seconds, experiment_id))
        self.conn.commit()

    def merge(self, other_path: str) -> None:
        """Append every experiment of the results file ``other_path`` (ids remapped; planner configs shared)."""
        src = sqlite3.connect(other_path)
        try:
            planners = {}
            for pid, name, settings in src.execute("SELECT id, name, settings FROM plannerConfigs"):
                planners[pid] = self.planner_id(name, json.loads(settings) if settings else {})
            cols = list(RUN_COLUMNS)
            exp_cols = ["name", "totaltime", "timelimit", "memorylimit", "runcount", "version", "hostname",
                        "cpuinfo", "date", "seed", "setup"]
            for eid, *values in src.execute(f"SELECT id, {', '.join(exp_cols)} FROM experiments"):
                cur = self.conn.execute(f"INSERT INTO experiments ({', '.join(exp_cols)}) "
                                        f"VALUES ({', '.join('?' * len(exp_cols))})", values)
                new = cur.lastrowid
                rows = src.execute(f"SELECT plannerid, {', '.join(cols)} FROM runs WHERE experimentid = ?", (eid,))
                self.conn.executemany(
                    f"INSERT INTO runs (experimentid, plannerid, {', '.join(cols)}) "
                    f"VALUES (?, ?, {', '.join('?' * len(cols))})",
                    [(new, planners[r[0]], *r[1:]) for r in rows])
            self.conn.commit()
        finally:
            src.close()
