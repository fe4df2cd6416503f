"""Two `seeder-bench run` on one ``--out``: one results file, written by two connections at once, still
holds one experiment per setup, one planner per configuration and one run per problem; and `run`'s
numeric flags out of range are one-line errors."""

import sqlite3
import threading

import pytest
from typer.testing import CliRunner

from benchmark.results import ResultsDB

SETUP = {"dataset": "d.zarr", "split": "test", "observation": "state"}
SETTINGS = {"planner": "p", "planner_args": {}}


def _experiment(db):
    return db.experiment_id("d.zarr test [state]", SETUP, 10.0, 0, "state")


def test_an_experiment_made_by_two_runs_at_once_is_one(tmp_path):
    a, ids = ResultsDB(str(tmp_path)), []

    def other_run():
        with ResultsDB(str(tmp_path)) as b:
            ids.append(_experiment(b))

    def between_lookup_and_insert(sql):  # the other run asks while this one has looked and not inserted
        if sql.startswith("SELECT setup FROM experiments WHERE name"):
            a.conn.set_trace_callback(None)
            t = threading.Thread(target=other_run)
            t.start()
            t.join(timeout=1.0)  # it may wait for this run's transaction; that is the point
            threads.append(t)

    threads = []
    a.conn.set_trace_callback(between_lookup_and_insert)
    mine = _experiment(a)
    for t in threads:
        t.join()
    assert threads and ids == [mine]
    assert a.conn.execute("SELECT count(*) FROM experiments").fetchone()[0] == 1
    a.close()


def test_a_problem_recorded_by_two_runs_keeps_one_row(tmp_path):
    a, b = ResultsDB(str(tmp_path)), ResultsDB(str(tmp_path))
    eid, pid = _experiment(a), a.planner_id("p", SETTINGS)
    assert (_experiment(b), b.planner_id("p", SETTINGS)) == (eid, pid)
    assert a.add_run(eid, pid, {"problem": 0, "failure": "", "time": 1.0})
    assert not b.add_run(eid, pid, {"problem": 0, "failure": "timeout", "time": 2.0})  # no IntegrityError
    assert b.add_run(eid, pid, {"problem": 1, "failure": "", "time": 3.0})
    rows = a.conn.execute("SELECT problem, time FROM runs JOIN run_details ON runid = id ORDER BY problem").fetchall()
    assert rows == [(0, 1.0), (1, 3.0)]
    assert a.conn.execute("SELECT runcount FROM experiments").fetchone()[0] == 2
    assert a.conn.execute("SELECT count(*) FROM run_details").fetchone()[0] == 2
    a.close()
    b.close()


def test_a_file_with_duplicates_from_an_earlier_race_is_merged_on_open(tmp_path):
    with ResultsDB(str(tmp_path)) as db:
        eid, pid = _experiment(db), db.planner_id("p", SETTINGS)
        db.add_run(eid, pid, {"problem": 0, "failure": "", "time": 1.0})
        path = db.path
    raw = sqlite3.connect(path)  # what the race left: the same setup and configuration twice
    raw.execute("DROP INDEX experiments_setup")
    raw.execute("DROP INDEX planner_settings")
    raw.execute("INSERT INTO experiments (name, setup, runcount, totaltime) "
                "SELECT name, setup, 2, 5.0 FROM experiments")
    raw.execute("INSERT INTO plannerConfigs (name, settings) SELECT name, settings FROM plannerConfigs")
    for problem, time in ((0, 9.0), (1, 4.0)):
        rid = raw.execute("INSERT INTO runs (experimentid, plannerid, time) VALUES (2, 2, ?)", (time,)).lastrowid
        raw.execute("INSERT INTO run_details (runid, problem) VALUES (?, ?)", (rid, problem))
    raw.commit()
    raw.close()
    with ResultsDB(str(tmp_path)) as db:
        c = db.conn
        assert c.execute("SELECT id, runcount FROM experiments").fetchall() == [(eid, 2)]
        assert c.execute("SELECT id FROM plannerConfigs").fetchall() == [(pid,)]
        assert c.execute("SELECT problem, time FROM runs JOIN run_details ON runid = id "
                         "ORDER BY problem").fetchall() == [(0, 1.0), (1, 4.0)]


@pytest.mark.parametrize("flag, value, message", [
    ("--workers", "0", "--workers must be >= 1, got 0"),
    ("--seed", "-1", "--seed must be >= 0, got -1"),
    ("--timeout", "inf", "--timeout must be a finite number > 0, got inf"),
    ("--timeout", "0", "--timeout must be a finite number > 0, got 0.0"),
    ("--limit", "-5", "--limit must be >= 1, got -5"),
])
def test_bad_run_flags_are_one_line(tmp_path, flag, value, message):
    from benchmark.cli import app

    res = CliRunner().invoke(app, ["run", "--planner", "linear", "--dataset", str(tmp_path / "d.zarr"),
                                   "--out", str(tmp_path / "out"), flag, value])
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and lines == [f"error: {message}"], res.output
    assert not (tmp_path / "out").exists()
