"""Scoring trajectories from a file, and the report over result folders (tables, plots, merged database)."""

import os
import sqlite3

import numpy as np
import pytest

from benchmark.cases import Case
from benchmark.columns import load_columns, summary
from benchmark.offline import load_trajectories, score_file
from benchmark.recording import RunSpec
from benchmark.report import write_report
from benchmark.results import DB_NAME
from benchmark.tables import sections
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.world.scene import Cuboid, Scene
from datagen.world.types import Problem

ROBOT = default_robot()
# The box sits beside the hand: turning joint 1 positive sweeps into it, negative moves away.
SCENE = Scene.from_primitives("cubby", [Cuboid(np.array([0.31 * np.cos(0.6), 0.31 * np.sin(0.6), 0.59]),
                                               np.array([0.05, 0.05, 0.05]))])
TURNS = (-0.3, 1.2, -0.3, -0.4)


def lines() -> np.ndarray:
    return np.stack([np.linspace(NEUTRAL_Q, NEUTRAL_Q + [t, 0, 0, 0, 0, 0, 0], 32) for t in TURNS])


def cases() -> list[Case]:
    out = []
    for j, q in enumerate(lines()):
        goal = ROBOT.ee_pose(q[-1]) + ([0.006, 0, 0, 0, 0, 0, 0] if j == 2 else 0)
        p = Problem(0, q[0], goal, q[-1], q[-1:], "base")
        out.append(Case(j, p, SCENE, (), "cubby" if j < 2 else "tabletop", j == 3))
    return out


def write_npz(path, **arrays):
    np.savez(path, **arrays)
    return str(path)


def test_scored_file_rows_and_reasons(tmp_path):
    q = lines()
    q[3, 4, 1] = np.nan
    f = write_npz(tmp_path / "mine.npz", problem=np.arange(4), waypoints=q, dt=np.full(4, 0.1),
                  plan_time=np.array([0.01, 0.02, 0.03, 0.04]))
    spec = RunSpec("mine", {}, split="all")
    assert score_file(f, cases(), str(tmp_path / "res"), spec) == 4
    assert score_file(f, cases(), str(tmp_path / "res"), spec) == 0  # rescoring the same file adds nothing
    conn = sqlite3.connect(tmp_path / "res" / DB_NAME)
    got = conn.execute("SELECT problem, failure, solved, time, total_time FROM runs JOIN run_details ON runid = id "
                       "ORDER BY problem").fetchall()
    assert [g[:3] for g in got] == [(0, "", 1), (1, "collision", 1), (2, "goal_translation", 1), (3, "nan", 0)]
    assert [g[3] for g in got] == [g[4] for g in got] == [0.01, 0.02, 0.03, 0.04]


def test_trajectory_files_are_checked(tmp_path):
    with pytest.raises(FileNotFoundError, match="trajectory file not found"):
        load_trajectories(str(tmp_path / "none.npz"))
    with pytest.raises(ValueError, match="missing arrays dt"):
        load_trajectories(write_npz(tmp_path / "a.npz", problem=np.arange(2), waypoints=np.zeros((2, 32, 7))))
    with pytest.raises(ValueError, match=r"waypoints must be \(N=2, T, 7\)"):
        load_trajectories(write_npz(tmp_path / "b.npz", problem=np.arange(2), waypoints=np.zeros((2, 32, 6)),
                                    dt=np.ones(2)))
    with pytest.raises(ValueError, match="problem indices repeat"):
        load_trajectories(write_npz(tmp_path / "c.npz", problem=np.zeros(2), waypoints=np.zeros((2, 32, 7)),
                                    dt=np.ones(2)))


def test_report_tables_plots_and_merged_database(tmp_path):
    q = lines()
    good = write_npz(tmp_path / "good.npz", problem=np.arange(4), waypoints=q, dt=np.full(4, 0.1),
                     plan_time=np.array([0.01, 0.5, 0.03, 0.02]), solved=np.array([True, True, True, True]))
    half = write_npz(tmp_path / "half.npz", problem=np.arange(4), waypoints=q, dt=np.full(4, 0.2),
                     plan_time=np.full(4, 0.1), solved=np.array([True, True, False, True]))
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    score_file(good, cases(), a, RunSpec("good", {}, split="all"))
    score_file(half, cases(), b, RunSpec("half", {}, split="all"))
    cols = {c.label: c for c in load_columns([a, b])}
    s = summary(cols["good [depth]"].runs)
    # successes: problems 0 and 3 (1 collides, 2 is 6 mm off)
    assert s["success"] == 50.0 and s["success_loose"] == 75.0
    assert s["time"] == pytest.approx(0.015) and s["motion_time"] == pytest.approx(3.1)
    assert summary(cols["half [depth]"].runs)["motion_time"] == pytest.approx(6.2)

    out = str(tmp_path / "report")
    paths = write_report([a, b], out)
    md = open(os.path.join(out, "report.md")).read()
    # one section for the problem set and observation, a row per planner
    assert md.count("## (no dataset) (all) · depth") == 1
    assert "| planner | problems | success δ % | plan time mean s | p75 s | p98 s |" in md
    assert "| good | 4 | 50.0 | 0.015 |" in md and "| half | 4 | 50.0 | 0.100 | 0.100 | 0.100 |" in md
    assert "| planner | cubby (n=2) | tabletop (n=2) | all (n=4) |" in md
    assert "| good | 50.0 % · 0.010 s | 50.0 % · 0.020 s | 50.0 % · 0.015 s |" in md
    # no expert run and no dataset: the expert's effort is unknown, said as such
    assert "| good | 50.0 % · 0.015 s |" in md and "expert: unknown (n=4)" in md
    assert "no expert run on this dataset in the report" in md
    assert "Plan time against expert" not in md  # no expert among these runs
    # a `linear` run marks the problems whose straight line collides: here 1 and 3 (given 1's line)
    lin = q.copy()
    lin[3] = q[1]
    score_file(write_npz(tmp_path / "lin.npz", problem=np.arange(4), waypoints=lin, dt=np.full(4, 0.1),
                         plan_time=np.full(4, 0.001)), cases(), b, RunSpec("linear", {}, split="all"))
    cols = {c.label: c for c in load_columns([a, b])}
    # plan-time ratios against a reference: good's successes take 0.01 and 0.02 s, half's 0.1 s; on the
    # problems whose line collides only problem 3 succeeds (0.02 s against 0.1 s)
    (_, got), *rest = sections(list(cols.values()), reference="good")
    got = {t.title: t for t in got}
    speed = got["Plan time against good"]
    # no column for the expert's tail (nothing says which problems it is), one for the straight line's
    assert speed.header == ["planner", "mean", "p75", "p98", "mean, both solved",
                            "mean, both solved: straight line collides"]
    assert speed.rows[0] == ["half", "×0.15", "×0.18", "×0.20", "×0.15 (n=2)", "×0.20 (n=1)"]
    # linear succeeds on problem 0 only (0.001 s; good: 0.01 s there, 0.015 s on average over its two):
    # the per-planner ratio compares different problems (marked: one success behind it), both-solved
    # compares problem 0 alone; on the problems its line collides it has no success
    assert speed.rows[1] == ["linear", "×15.00 (1 success)", "×17.50 (1 success)", "×19.80 (1 success)",
                             "×10.00 (n=1)", "–"]
    by = got["By difficulty: success · mean plan time"]
    assert by.header == ["planner", "expert: unknown (n=4)", "straight line collides (n=2)",
                         "straight line free (n=2)"]
    assert by.rows[0] == ["good", "50.0 % · 0.015 s", "50.0 % · 0.020 s", "50.0 % · 0.010 s"]
    assert "the straight line from the linear [depth] run" in by.note
    tail = got["Tail: the straight line collides, by set"]
    assert tail.header == ["planner", "cubby (n=1)", "tabletop (n=1)", "all (n=2)"]
    assert tail.rows[1] == ["half", "0.0 % · – s", "100.0 % · 0.100 s", "50.0 % · 0.100 s"]
    assert "| collision | 1 (25.0 %) | 1 (25.0 %) |" in md and "| no_solution | 0 (0.0 %) | 1 (25.0 %) |" in md
    assert "<table>" in open(os.path.join(out, "report.html")).read()
    for png in ("plan_time.png", "success_vs_budget.png"):
        assert os.path.getsize(os.path.join(out, png)) > 10_000
    assert "failed plans of runs whose dataset is not at its recorded path are not drawn" in md  # hand-made cases
    assert_planner_arena_layout(os.path.join(out, DB_NAME), planners=2, runs=8)
    assert os.path.join(out, DB_NAME) in paths


def assert_planner_arena_layout(path: str, planners: int, runs: int) -> None:
    """OMPL's benchmark database as Planner Arena reads it (plannerarena/database.py, load_database):
    an experiment is a problem set holding the runs of several planners, every ``runs`` column after
    the three keys is an attribute it plots (so numbers only), experiment columns after the twelfth are
    parameters, and ``version`` sorts the experiments."""
    conn = sqlite3.connect(path)
    (n_exp,), = conn.execute("SELECT count(*) FROM experiments").fetchall()
    assert n_exp == 1  # both folders ran the same problem set
    assert conn.execute("SELECT count(DISTINCT plannerid), count(*) FROM runs").fetchone() == (planners, runs)
    info = conn.execute("PRAGMA table_info(runs)").fetchall()
    assert [r[1] for r in info[:3]] == ["id", "experimentid", "plannerid"] and info[3][1] == "success"
    assert {r[2] for r in info[3:]} <= {"BOOLEAN", "REAL", "ENUM"}  # measures: no identifier, no count
    assert not {"problem", "dt", "n_waypoints", "graph_planner"} & {r[1] for r in info}
    assert {"trajectory", "phase_times", "failure"} <= {r[1] for r in conn.execute("PRAGMA table_info(run_details)")}
    assert [r[1] for r in conn.execute("PRAGMA table_info(experiments)")][12:] == ["observation"]
    version, observation = conn.execute("SELECT version, observation FROM experiments").fetchone()
    assert version.startswith("seeder ") and observation == "depth"
    assert conn.execute("SELECT description FROM enums WHERE name = 'status' AND value = 0").fetchone() == ("success",)
    conn.close()


def test_report_needs_results(tmp_path):
    with pytest.raises(FileNotFoundError, match="no results.sqlite"):
        write_report([str(tmp_path)], str(tmp_path / "out"))


def test_failure_table_groups_no_solution_by_the_planners_reason():
    from benchmark.tables import failure_reason

    a = failure_reason("no_solution",
                       "start in collision for the planning model (world, link hulls: penetration 2.1 mm)")
    b = failure_reason("no_solution", "start in collision for the planning model (self, link hulls: penetration 9 mm)")
    assert a == b == "no_solution: start in collision for the planning model"
    assert failure_reason("no_solution", "rejected planning collision ×3; BIT* found no path in 5 s") == \
        "no_solution: rejected planning collision ×N"
    assert failure_reason("no_solution", "") == "no_solution"
    assert failure_reason("collision", "panda_hand vs cuboid 3") == "collision"


def labelled_store(path: str, labels: tuple[str, ...], codes: list[int]) -> str:
    """The four problems of :func:`cases` as a store in the layout `seeder-data import` writes: each
    problem's set in ``problems/label`` (codes; names in its ``labels`` attribute)."""
    from datagen.store.dataset import ARRAYS, DatasetWriter, Spec, scenes_to_columns
    from datagen.store.splits import SPLITS

    cs, P = cases(), 4
    cols = {f"scenes/{k}": v for k, v in scenes_to_columns([SCENE]).items()}
    cols["scenes/split"] = np.array([SPLITS.index("test")])
    q = lines()
    blocks = {**cols, "problems/scene": np.zeros(P), "problems/origin": np.zeros(P),
              "problems/start_q": q[:, 0], "problems/goal_pose": np.stack([c.problem.goal_pose for c in cs]),
              "problems/goal_q": q[:, -1], "problems/goal_ik": q[:, -1:], "problems/n_goal_ik": np.ones(P),
              "problems/trajectory": q, "problems/dt": np.full(P, 0.1), "problems/graph_planner": np.zeros(P),
              "problems/solve_time": np.zeros(P), "problems/iterations": np.zeros(P),
              "problems/views": np.full((P, 4), -1), "views/scene": np.zeros(0), "views/depth": np.zeros((0, 16, 16)),
              "views/K": np.zeros((0, 3, 3)), "views/T_base_cam": np.zeros((0, 4, 4))}
    extra = {"problems/label": Spec("int32", (), labels)}
    w = DatasetWriter(path, {"scenes": 1, "problems": P, "views": 0},
                      {"K": 1, "C": 0, "G": 1, "M": 4, "H": 16, "W": 16},
                      {"schema": "seeder-dataset", "version": 1, "seed": 0, "config": {"note": "test store"}},
                      extra=extra)
    w.append({**{k: np.asarray(v, dtype=ARRAYS[k].dtype) for k, v in blocks.items()},
              "problems/label": np.array(codes, np.int32)})
    w.close()
    return path


def test_report_by_problem_set_with_provenance_and_names(tmp_path):
    from benchmark.results import machine
    from datagen.store.fingerprint import dataset_hash

    store = labelled_store(str(tmp_path / "sets.zarr"), ("global_solvable", "hybrid_solvable", "unused"), [0, 0, 1, 1])
    good = write_npz(tmp_path / "good.npz", problem=np.arange(4), waypoints=lines(), dt=np.full(4, 0.1),
                     plan_time=np.array([0.01, 0.5, 0.03, 0.02]))
    res = str(tmp_path / "res")
    score_file(good, cases(), res, RunSpec("good", {}, split="all", dataset=store, label="mine, tuned"))
    out = str(tmp_path / "report")
    write_report([res], out)
    md = open(os.path.join(out, "report.md")).read()
    # successes: 0 (global), 3 (hybrid); 1 collides, 2 misses the goal by 6 mm; a set without problems is left out
    assert "| planner | global_solvable (n=2) | hybrid_solvable (n=2) | all (n=4) |" in md
    # success δ and mean plan time over successes
    assert "| mine, tuned | 50.0 % · 0.010 s | 50.0 % · 0.020 s | 50.0 % · 0.015 s |" in md
    # provenance: the dataset, its hash, split, which problems, seed; the planner's problems, --limit, version,
    # machine
    assert (f"| sets.zarr all [depth] | {os.path.abspath(store)} | {dataset_hash(store)} | all | all of the split | "
            "depth | 0 |") in md
    assert "| mine, tuned [depth] | 4 | all | seeder " in md and machine() in md
    # the failure pictures come from the store: the collision is drawn
    assert os.path.getsize(os.path.join(out, "failures.png")) > 10_000


def test_a_changed_dataset_is_not_resumed(tmp_path):
    import zarr

    store = labelled_store(str(tmp_path / "sets.zarr"), ("a", "b"), [0, 1, 0, 1])
    f = write_npz(tmp_path / "good.npz", problem=np.arange(2), waypoints=lines()[:2], dt=np.full(2, 0.1))
    spec = RunSpec("good", {}, split="all", dataset=store)
    score_file(f, cases(), str(tmp_path / "res"), spec)
    zarr.open_group(store, mode="r+").attrs["seed"] = 1  # regenerated in place: another dataset
    with pytest.raises(ValueError, match="is not the dataset this folder's experiment"):
        score_file(f, cases(), str(tmp_path / "res"), spec)


def test_a_results_folder_of_an_earlier_version_still_resumes(tmp_path):
    """Sessions record the store's hash as benchmark.recording computed it before the store had one fingerprint
    (datagen.store.fingerprint): root attributes and every array's name, shape and dtype. Such a folder resumes."""
    import hashlib
    import json

    import zarr

    store = labelled_store(str(tmp_path / "sets.zarr"), ("a", "b"), [0, 1, 0, 1])
    spec, res = RunSpec("good", {}, split="all", dataset=store), str(tmp_path / "res")
    half = write_npz(tmp_path / "half.npz", problem=np.arange(2), waypoints=lines()[:2], dt=np.full(2, 0.1))
    assert score_file(half, cases(), res, spec) == 2
    root = zarr.open_group(store, mode="r")
    arrays = sorted((name, list(a.shape), str(a.dtype)) for name, a in root.members(max_depth=None)
                    if isinstance(a, zarr.Array))
    text = json.dumps({"attrs": dict(root.attrs), "arrays": arrays}, sort_keys=True, default=str)
    conn = sqlite3.connect(os.path.join(res, DB_NAME))
    with conn:
        conn.execute("UPDATE sessions SET dataset_hash = ?", (hashlib.sha256(text.encode()).hexdigest()[:16],))
    conn.close()
    every = write_npz(tmp_path / "all.npz", problem=np.arange(4), waypoints=lines(), dt=np.full(4, 0.1))
    assert score_file(every, cases(), res, spec) == 2  # resumed: only the two problems not scored yet


def test_report_on_an_experiment_without_successes(tmp_path):
    f = write_npz(tmp_path / "none.npz", problem=np.arange(4), waypoints=lines(), dt=np.full(4, 0.1),
                  solved=np.zeros(4, bool))
    score_file(f, cases(), str(tmp_path / "res"), RunSpec("nothing", {}, split="all"))
    write_report([str(tmp_path / "res")], str(tmp_path / "out"))  # used to fail: log scale of no values
    md = open(tmp_path / "out" / "report.md").read()
    assert "| nothing | 4 | 0.0 | – | – | – |" in md
    assert "| no_solution | 4 (100.0 %) |" in md
    for png in ("plan_time.png", "success_vs_budget.png"):
        assert os.path.getsize(tmp_path / "out" / png) > 10_000


def test_report_into_its_own_input_folder_keeps_the_results(tmp_path):
    from typer.testing import CliRunner

    from benchmark.cli import app
    from benchmark.results import read_entries

    d = str(tmp_path / "d")
    f = write_npz(tmp_path / "good.npz", problem=np.arange(4), waypoints=lines(), dt=np.full(4, 0.1))
    score_file(f, cases(), d, RunSpec("good", {}, split="all"))
    before = read_entries(os.path.join(d, DB_NAME))
    for extra in ([], ["--overwrite"]):
        r = CliRunner().invoke(app, ["report", d, "--out", d, *extra])
        assert r.exit_code == 0, r.output
    assert read_entries(os.path.join(d, DB_NAME)) == before  # the input is untouched
    merged = read_entries(os.path.join(d, "merged.sqlite"))
    assert [e["rows"] for e in merged] == [e["rows"] for e in before]
    assert "Planner Arena database: merged.sqlite" in open(os.path.join(d, "report.md")).read()
    assert sorted(os.listdir(d)) == ["merged.sqlite", "plan_time.png", "report.html", "report.md", DB_NAME,
                                     "success_vs_budget.png"]


# The layout results files had before experiments were problem sets (one experiment per planner, text
# columns in `runs`): such a file must still load and resume.
# (`penetration` in metres; `no_view` runs timed 0 s)
LEGACY_RUNS = ("problem INTEGER, solved BOOLEAN, success BOOLEAN, success_loose BOOLEAN, time REAL, total_time REAL, "
               "translation_error_mm REAL, orientation_error_deg REAL, max_jerk REAL, motion_time REAL, "
               "optimal_time REAL, collision BOOLEAN, collision_waypoint REAL, penetration REAL, failure VARCHAR(32), "
               "failure_detail TEXT, status ENUM, scene_kind VARCHAR(32), graph_planner BOOLEAN, views VARCHAR(64), "
               "phase_times TEXT, trajectory BLOB, n_waypoints INTEGER, dt REAL")
LEGACY_SCHEMA = f"""
CREATE TABLE experiments (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512), totaltime REAL, timelimit REAL,
  memorylimit REAL, runcount INTEGER, version VARCHAR(128), hostname VARCHAR(1024), cpuinfo TEXT, date DATETIME,
  seed INTEGER, setup TEXT);
CREATE TABLE plannerConfigs (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512) NOT NULL, settings TEXT);
CREATE TABLE enums (name VARCHAR(512), value INTEGER, description TEXT, PRIMARY KEY (name, value));
CREATE TABLE runs (id INTEGER PRIMARY KEY AUTOINCREMENT, experimentid INTEGER, plannerid INTEGER, {LEGACY_RUNS},
  FOREIGN KEY (experimentid) REFERENCES experiments(id) ON DELETE CASCADE,
  FOREIGN KEY (plannerid) REFERENCES plannerConfigs(id) ON DELETE CASCADE);
CREATE UNIQUE INDEX runs_problem ON runs (experimentid, problem);
CREATE TABLE progress (runid INTEGER, time REAL, PRIMARY KEY (runid, time));
"""


def old_value(row: dict, column: str):
    """A run's value as the older code stored it: penetration in metres, a run without a plan call 0 s."""
    if column == "penetration":
        return None if row["penetration_mm"] is None else row["penetration_mm"] / 1000
    if column in ("time", "total_time") and row["failure"] == "no_view":
        return 0.0
    return row[column]


def legacy_file(folder: str, specs: dict, rows: dict) -> None:
    """Write ``rows[name]`` (run rows) of each ``specs[name]`` as the older code did."""
    import json

    os.makedirs(folder)
    conn = sqlite3.connect(os.path.join(folder, DB_NAME))
    conn.executescript(LEGACY_SCHEMA)
    cols = [c.split()[0] for c in LEGACY_RUNS.split(", ")]
    for name, spec in specs.items():
        setup = {"planner": spec.planner, "planner_args": spec.planner_args, **spec.setup()}
        eid = conn.execute("INSERT INTO experiments (name, totaltime, timelimit, memorylimit, runcount, version, "
                           "setup) VALUES (?, 1.5, 30, 0, ?, '', ?)",
                           (f"{name} [depth]", len(rows[name]), json.dumps(setup, sort_keys=True))).lastrowid
        pid = conn.execute("INSERT INTO plannerConfigs (name, settings) VALUES (?, '{}')", (name,)).lastrowid
        for r in rows[name]:
            conn.execute(f"INSERT INTO runs (experimentid, plannerid, {', '.join(cols)}) "
                         f"VALUES (?, ?, {', '.join('?' * len(cols))})", (eid, pid, *(old_value(r, c) for c in cols)))
    conn.commit()
    conn.close()


def test_an_older_results_file_loads_and_resumes(tmp_path):
    from benchmark.results import ResultsDB, read_entries

    # rows scored by this code, written in the older layout
    good = write_npz(tmp_path / "good.npz", problem=np.arange(4), waypoints=lines(), dt=np.full(4, 0.1),
                     plan_time=np.full(4, 0.01))
    half = write_npz(tmp_path / "half.npz", problem=np.arange(2), waypoints=lines()[:2], dt=np.full(2, 0.2),
                     plan_time=np.full(2, 0.1))
    specs = {"good": RunSpec("good", {}, split="all"), "half(k=1)": RunSpec("half", {"k": 1}, split="all")}
    scored = str(tmp_path / "scored")
    score_file(good, cases(), scored, specs["good"])
    score_file(half, cases(), scored, specs["half(k=1)"])
    rows = {e["name"]: e["rows"] for e in read_entries(os.path.join(scored, DB_NAME))}
    old = str(tmp_path / "old")
    legacy_file(old, specs, rows)
    # read as it is
    cols = {c.label: c for c in load_columns([old])}
    assert sorted(cols) == ["good [depth]", "half(k=1) [depth]"]
    assert list(cols["good [depth]"].runs["failure"]) == ["", "collision", "goal_translation", ""]
    assert cols["half(k=1) [depth]"].setup["planner_args"] == {"k": 1}
    assert np.isnan(cols["good [depth]"].runs["max_jerk_interior"]).all()  # a column the file has not
    # resumed: migrated on opening for writing, nothing scored twice, a third planner joins the experiment
    assert score_file(good, cases(), old, specs["good"]) == 0
    assert score_file(half, cases(), old, specs["half(k=1)"]) == 0
    assert score_file(good, cases(), old, RunSpec("again", {}, split="all")) == 4
    conn = sqlite3.connect(os.path.join(old, DB_NAME))
    assert conn.execute("SELECT name, runcount, totaltime FROM experiments").fetchall() == [
        ("(no dataset) all [depth]", 10, 3.0)]
    assert "trajectory" not in [r[1] for r in conn.execute("PRAGMA table_info(runs)")]
    assert conn.execute("SELECT count(*) FROM run_details").fetchone()[0] == 10
    conn.close()
    assert [e["rows"] for e in read_entries(os.path.join(old, DB_NAME))][:2] == \
        [[{**r, **{k: None for k in r if k in ("max_jerk_interior",) or k.startswith("path_length")}}
          for r in rows[n]] for n in ("good", "half(k=1)")]
    with ResultsDB(old):  # opening a migrated file again changes nothing
        pass
    assert len(read_entries(os.path.join(old, DB_NAME))) == 3


def test_merged_database_opens_in_planner_arena(tmp_path):
    """Planner Arena's own loader (plannerarena 1.0.1, plannerarena/database.py) where it is installed."""
    database = pytest.importorskip("plannerarena.database")

    q = lines()
    for name, dt in (("good", 0.1), ("slow", 0.2)):
        f = write_npz(tmp_path / f"{name}.npz", problem=np.arange(4), waypoints=q, dt=np.full(4, dt),
                      plan_time=np.full(4, dt))
        score_file(f, cases(), str(tmp_path / name), RunSpec(name, {}, split="all"))
    write_report([str(tmp_path / "good"), str(tmp_path / "slow")], str(tmp_path / "out"))
    data = database.load_database(str(tmp_path / "out" / DB_NAME))
    assert data["problem_names"] == ["(no dataset) all [depth]"]
    assert sorted(data["runs"]["planner"].cast(str).unique().to_list()) == ["good", "slow"]
    assert "success" in data["attributes"] and "penetration mm" in data["attributes"]  # its names: _ as space
    assert not {"trajectory", "problem", "dt", "n waypoints", "graph planner"} & set(data["attributes"])
    # a planner's mean time over its runs is over the runs that planned: none here is untimed
    assert data["runs"]["time"].null_count() == 0
    assert data["parameters"] == ["observation"]


def test_provenance_says_which_problems_an_experiment_took(tmp_path):
    f = write_npz(tmp_path / "two.npz", problem=np.array([0, 2]), waypoints=lines()[[0, 2]], dt=np.full(2, 0.1))
    taken = {"sets": ["cubby", "tabletop"], "sample": 2, "taken": {"cubby": 1, "tabletop": 1}}
    score_file(f, cases(), str(tmp_path / "res"), RunSpec("good", {}, split="all", selection=taken))
    write_report([str(tmp_path / "res")], str(tmp_path / "out"))
    md = open(tmp_path / "out" / "report.md").read()
    name = "(no dataset) all sets cubby, tabletop · sample 2 [depth]"
    assert f"| {name} | – | – | all | sets cubby, tabletop · sample 2: cubby 1, tabletop 1 | depth |" in md


def test_successes_without_plan_times_are_said_as_such(tmp_path):
    f = write_npz(tmp_path / "untimed.npz", problem=np.arange(4), waypoints=lines(), dt=np.full(4, 0.1))
    score_file(f, cases(), str(tmp_path / "res"), RunSpec("untimed", {}, split="all"))
    (entry,) = load_columns([str(tmp_path / "res")])
    s = summary(entry.runs)
    assert (s["successes"], s["timed"]) == (2, 0) and np.isnan(s["time"])  # NULL times, not 0 s
    write_report([str(tmp_path / "res")], str(tmp_path / "out"))
    md = open(tmp_path / "out" / "report.md").read()
    assert "no plan times recorded for untimed" in md and "| untimed | 4 | 50.0 | – | – | – |" in md
