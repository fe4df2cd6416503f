"""Scoring trajectories from a file, and the report over result folders (tables, plots, merged database)."""

import os
import sqlite3

import numpy as np
import pytest

from benchmark.cases import Case
from benchmark.offline import load_trajectories, score_file
from benchmark.recording import RunSpec
from benchmark.report import load_columns, summary, tables, write_report
from benchmark.results import DB_NAME
from datagen.robot import NEUTRAL_Q, default_robot
from datagen.scene import Cuboid, Scene
from datagen.types import Problem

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
    got = conn.execute("SELECT problem, failure, solved, time, total_time FROM runs ORDER BY problem").fetchall()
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
    assert "| success rate δ (5 mm, 2.86°) % | 50.0 | 50.0 |" in md
    assert "| plan time mean s | 0.015 | 0.100 |" in md
    assert "| cubby | 50.0 % · 0.010 s (n=2) | 50.0 % · 0.100 s (n=2) |" in md
    assert "| needed the graph planner | 100.0 % · 0.020 s (n=1) | 100.0 % · 0.100 s (n=1) |" in md
    assert "Plan time against expert" not in md  # no expert among these runs
    # a `linear` run marks the problems whose straight line collides: here 1 and 3 (given 1's line)
    lin = q.copy()
    lin[3] = q[1]
    score_file(write_npz(tmp_path / "lin.npz", problem=np.arange(4), waypoints=lin, dt=np.full(4, 0.1),
                         plan_time=np.full(4, 0.001)), cases(), b, RunSpec("linear", {}, split="all"))
    cols = {c.label: c for c in load_columns([a, b])}
    # plan-time ratios against a reference: good's successes take 0.01 and 0.02 s, half's 0.1 s; on the
    # problems whose line collides only problem 3 succeeds (0.02 s against 0.1 s)
    got = {t[0]: t for t in tables(list(cols.values()), reference="good")}
    (_, _, rows), = [v for k, v in got.items() if k.startswith("Plan time against good")]
    assert rows[0] == ["half [depth]", "×0.15", "×0.18", "×0.20", "×0.20", "×0.20", "×0.20", "×0.20", "×0.20", "×0.20"]
    (_, _, rows), = [v for k, v in got.items() if k.startswith("By difficulty")]
    assert rows[-1][:3] == ["straight line collides (linear's collision)", "50.0 % · 0.020 s (n=2)",
                            "50.0 % · 0.100 s (n=2)"]
    assert "| collision | 1 (25.0 %) | 1 (25.0 %) |" in md and "| no_solution | 0 (0.0 %) | 1 (25.0 %) |" in md
    assert "<table>" in open(os.path.join(out, "report.html")).read()
    for png in ("plan_time.png", "success_vs_budget.png"):
        assert os.path.getsize(os.path.join(out, png)) > 10_000
    assert "failure pictures skipped" in md  # hand-made cases have no dataset to draw from
    conn = sqlite3.connect(os.path.join(out, DB_NAME))
    assert conn.execute("SELECT count(*) FROM experiments").fetchone()[0] == 2
    assert conn.execute("SELECT count(*) FROM runs").fetchone()[0] == 8
    # Planner Arena reads runs' attributes from the 4th column on, and experiment parameters after 12
    runs_cols = [r[1] for r in conn.execute("PRAGMA table_info(runs)")]
    assert runs_cols[:3] == ["id", "experimentid", "plannerid"] and "trajectory" in runs_cols
    assert len(conn.execute("PRAGMA table_info(experiments)").fetchall()) == 12
    assert conn.execute("SELECT description FROM enums WHERE name = 'status' AND value = 0").fetchone() == ("success",)
    assert os.path.join(out, DB_NAME) in paths


def test_report_needs_results(tmp_path):
    with pytest.raises(FileNotFoundError, match="no results.sqlite"):
        write_report([str(tmp_path)], str(tmp_path / "out"))


def test_failure_table_groups_no_solution_by_the_planners_reason():
    from benchmark.report import failure_reason

    a = failure_reason("no_solution", "start in collision for the planning model (world, link hulls: penetration 2.1 mm)")
    b = failure_reason("no_solution", "start in collision for the planning model (self, link hulls: penetration 9 mm)")
    assert a == b == "no_solution: start in collision for the planning model"
    assert failure_reason("no_solution", "rejected planning collision ×3; BIT* found no path in 5 s") == \
        "no_solution: rejected planning collision ×N"
    assert failure_reason("no_solution", "") == "no_solution"
    assert failure_reason("collision", "panda_hand vs cuboid 3") == "collision"
