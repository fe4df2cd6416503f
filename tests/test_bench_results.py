"""The results file as OMPL's tools read it: ``runs`` holds measures only, in named units, and a run the
planner never saw has no time (NULL, not 0 s); files of the layout before that read and resume the same."""

import json
import os
import sqlite3

import numpy as np

from benchmark.cases import Case
from benchmark.recording import RunSpec
from benchmark.results import DB_NAME, DETAIL_COLUMNS, FAILURES, RUN_COLUMNS, ResultsDB, read_entries
from benchmark.runner import run
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.world.scene import Scene
from datagen.world.types import Problem

ROBOT = default_robot()
IDENTIFIERS = ("problem", "graph_planner", "n_waypoints", "dt", "collision_waypoint")


def test_runs_hold_measures_and_a_run_never_planned_has_no_time(tmp_path):
    problem = Problem(0, NEUTRAL_Q, ROBOT.ee_pose(NEUTRAL_Q), NEUTRAL_Q, NEUTRAL_Q[None], "base")
    cases = [Case(j, problem, Scene.from_primitives("tabletop"), (), "tabletop", False) for j in range(2)]
    run(RunSpec("linear", observation="depth", split="all"), cases, str(tmp_path))  # no views: never planned
    conn = sqlite3.connect(os.path.join(tmp_path, DB_NAME))
    runs = [r[1] for r in conn.execute("PRAGMA table_info(runs)")]
    assert not set(IDENTIFIERS) & set(runs) and "penetration_mm" in runs and "penetration" not in runs
    assert set(IDENTIFIERS) <= {r[1] for r in conn.execute("PRAGMA table_info(run_details)")}
    assert conn.execute("SELECT r.time, r.total_time, d.failure FROM runs r JOIN run_details d ON d.runid = r.id "
                        "ORDER BY d.problem").fetchall() == [(None, None, "no_view")] * 2
    conn.close()
    (entry,) = read_entries(os.path.join(tmp_path, DB_NAME))
    assert [(r["problem"], r["time"]) for r in entry["rows"]] == [(0, None), (1, None)]


# The layout before identifiers left `runs`: problem, step and label columns there, penetration in metres,
# `no_view` runs timed 0 s, one unique index on (experiment, planner, problem).
OLD_RUNS = ", ".join(f"{k} {v}" for k, v in RUN_COLUMNS.items() if k != "penetration_mm") + \
    ", collision_waypoint REAL, penetration REAL, graph_planner BOOLEAN, problem INTEGER, n_waypoints INTEGER, dt REAL"
OLD_DETAILS = ", ".join(f"{k} {v}" for k, v in DETAIL_COLUMNS.items() if k not in IDENTIFIERS)


def old_file(folder: str) -> str:
    """Two runs of one planner as the layout before wrote them: a collision 4.2 mm deep, a problem without
    a view (timed 0 s)."""
    os.makedirs(folder)
    conn = sqlite3.connect(os.path.join(folder, DB_NAME))
    conn.executescript(f"""
        CREATE TABLE experiments (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512), totaltime REAL,
          timelimit REAL, memorylimit REAL, runcount INTEGER, version VARCHAR(128), hostname VARCHAR(1024),
          cpuinfo TEXT, date DATETIME, seed INTEGER, setup TEXT, observation VARCHAR(16));
        CREATE TABLE plannerConfigs (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512) NOT NULL, settings TEXT);
        CREATE TABLE runs (id INTEGER PRIMARY KEY AUTOINCREMENT, experimentid INTEGER, plannerid INTEGER, {OLD_RUNS});
        CREATE TABLE run_details (runid INTEGER PRIMARY KEY, {OLD_DETAILS});
        CREATE UNIQUE INDEX runs_planner_problem ON runs (experimentid, plannerid, problem);
    """)
    setup = RunSpec("mine", observation="depth", split="all").setup()
    conn.execute("INSERT INTO experiments (name, totaltime, runcount, setup, observation) VALUES (?, 1.0, 2, ?, ?)",
                 ("(no dataset) all [depth]", json.dumps(setup, sort_keys=True), "depth"))
    conn.execute("INSERT INTO plannerConfigs (name, settings) VALUES ('mine', ?)",
                 (json.dumps({"planner": "mine", "planner_args": {}}, sort_keys=True),))
    for p, failure, time, depth in ((0, "collision", 0.2, 0.0042), (1, "no_view", 0.0, None)):
        rid = conn.execute("INSERT INTO runs (experimentid, plannerid, success, solved, time, total_time, collision, "
                           "penetration, status, problem, dt, collision_waypoint) VALUES (1, 1, 0, ?, ?, ?, ?, ?, ?, "
                           "?, 0.1, ?)", (p == 0, time, time, p == 0, depth, FAILURES.index(failure), p,
                                          2.5 if p == 0 else None)).lastrowid
        conn.execute("INSERT INTO run_details (runid, failure, failure_detail) VALUES (?, ?, '')", (rid, failure))
    conn.commit()
    conn.close()
    return folder


def test_a_file_of_the_layout_before_reads_converted_and_resumes(tmp_path):
    folder = old_file(str(tmp_path / "old"))
    path = os.path.join(folder, DB_NAME)

    def rows():
        (entry,) = read_entries(path)
        return [(r["problem"], r["time"], r["penetration_mm"], r["collision_waypoint"], r["dt"]) for r in entry["rows"]]

    read = rows()
    assert [r[0] for r in read] == [0, 1] and read[1][1] is None  # the view-less run: no time
    assert np.isclose(read[0][2], 4.2) and read[0][1] == 0.2 and read[0][3:] == (2.5, 0.1)
    with ResultsDB(folder) as db:  # migrated in place
        assert db.done(1, 1) == {0, 1}
        assert not db.add_run(1, 1, {"problem": 0, "failure": ""})  # already there: not twice
        assert db.add_run(1, 1, {"problem": 2, "failure": "", "success": True, "time": 0.3})
    assert rows()[:2] == read and rows()[2][:2] == (2, 0.3)
    conn = sqlite3.connect(path)
    runs = [r[1] for r in conn.execute("PRAGMA table_info(runs)")]
    assert not set(IDENTIFIERS) & set(runs) and "penetration" not in runs
    assert conn.execute("SELECT penetration_mm FROM runs WHERE time IS NULL").fetchall() == [(None,)]
    conn.close()
    with ResultsDB(folder):  # a migrated file opens unchanged
        pass
    assert rows()[:2] == read
