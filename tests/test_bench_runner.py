"""The runner: every kind of bad planner output becomes its failure reason, the run goes on, and a
rerun resumes without duplicate rows. Planners run in real worker processes."""

import os
import sqlite3

import numpy as np
import pytest

from benchmark.cases import Case
from benchmark.recording import RunSpec
from benchmark.results import DB_NAME, decode_trajectory
from benchmark.runner import RunError, choose_views, run
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.world.scene import Cuboid, Scene
from datagen.world.types import Problem

PLANNERS = os.path.join(os.path.dirname(__file__), "bench_bad_planners.py")
SCENE = Scene.from_primitives("tabletop", [Cuboid(np.array([-0.6, 0.0, 0.2]), np.array([0.1, 0.1, 0.1]))])


def cases(n: int) -> tuple[list[Case], dict]:
    robot = default_robot()
    rng = np.random.default_rng(0)
    out, goals = [], {}
    for j in range(n):
        goal_q = NEUTRAL_Q + rng.uniform(-0.3, 0.3, 7)
        problem = Problem(scene=0, start_q=NEUTRAL_Q.copy(), goal_pose=robot.ee_pose(goal_q), goal_q=goal_q,
                          goal_ik=goal_q[None], origin="base")
        out.append(Case(j, problem, SCENE, (), "tabletop", j % 2 == 1))
        goals[j] = goal_q.tolist()
    return out, goals


def rows(folder: str) -> list[dict]:
    conn = sqlite3.connect(os.path.join(folder, DB_NAME))
    conn.row_factory = sqlite3.Row
    out = [dict(r) for r in conn.execute("SELECT * FROM runs JOIN run_details ON runid = id ORDER BY problem")]
    conn.close()
    return out


def test_every_bad_output_becomes_its_failure_and_the_run_goes_on(tmp_path):
    cs, goals = cases(13)
    spec = RunSpec(f"{PLANNERS}:misbehave", {"goals": goals}, observation="mesh", timeout=1.5)
    summary = run(spec, cs, str(tmp_path), workers=2)  # crashes and restarts while another worker plans
    got = {r["problem"]: r for r in rows(str(tmp_path))}
    expected = {0: "", 1: "exception", 2: "timeout", 3: "crash", 4: "crash", 5: "nan", 6: "wrong_shape",
                7: "bad_dt", 8: "no_solution", 9: "joint_limits", 10: "velocity", 11: "", 12: "no_view"}
    assert {j: r["failure"] for j, r in got.items()} == expected
    assert summary.done == 13 and summary.success == 2
    assert "planner bug" in got[1]["failure_detail"] and got[12]["failure_detail"] == "needs a depth view"
    assert "SIGABRT" in got[3]["failure_detail"] and "SIGSEGV" in got[4]["failure_detail"]
    # solved = a scorable trajectory came back; limit failures are solved but not successful
    assert [j for j, r in got.items() if r["solved"]] == [0, 9, 10, 11]
    assert got[9]["collision_waypoint"] == 10.0 and not got[9]["collision"]
    # successes are scored: the straight line ends exactly at the goal configuration
    for j in (0, 11):
        r = got[j]
        assert r["success"] and r["success_loose"] and r["translation_error_mm"] < 1e-6
        q = decode_trajectory(r["trajectory"], r["n_waypoints"])
        np.testing.assert_allclose(q, np.linspace(NEUTRAL_Q, goals[j], 32), atol=1e-6)
        assert r["dt"] == pytest.approx(0.1) and r["motion_time"] == pytest.approx(3.1)
        assert 0 <= r["time"] <= r["total_time"] < 1.5
    assert got[1]["graph_planner"] == 1 and got[0]["scene_kind"] == "tabletop"


def test_rerun_resumes_without_duplicates(tmp_path):
    cs, goals = cases(4)
    spec = RunSpec(f"{PLANNERS}:straight", {"goals": goals}, observation="mesh", timeout=10.0)
    first = run(spec, cs, str(tmp_path), limit=2)
    second = run(spec, cs, str(tmp_path), workers=2)
    third = run(spec, cs, str(tmp_path))
    assert (first.done, second.skipped, second.done, third.done) == (2, 2, 2, 0)
    assert sorted(r["problem"] for r in rows(str(tmp_path))) == [0, 1, 2, 3]
    redo = run(spec, cs[:1], str(tmp_path), overwrite=True)  # drops the four rows, plans the one again
    assert (redo.skipped, redo.done) == (0, 1) and [r["problem"] for r in rows(str(tmp_path))] == [0]
    run(spec, cs, str(tmp_path))
    # another configuration on the same problems is a second planner in the same experiment (OMPL's
    # layout: an experiment is a problem set); another observation is another experiment
    other = RunSpec(f"{PLANNERS}:straight", {"goals": goals, "dt": 0.2}, observation="mesh", timeout=10.0)
    run(other, cs[:1], str(tmp_path))
    conn = sqlite3.connect(os.path.join(str(tmp_path), DB_NAME))
    assert conn.execute("SELECT name, runcount, observation FROM experiments").fetchall() == [
        ("(no dataset) test [mesh]", 5, "mesh")]
    assert conn.execute("SELECT plannerid, count(*) FROM runs GROUP BY plannerid").fetchall() == [(1, 4), (2, 1)]
    assert [n for (n,) in conn.execute("SELECT name FROM plannerConfigs ORDER BY id")] == [
        f"bench_bad_planners.py:straight(goals={goals!r})", f"bench_bad_planners.py:straight(dt=0.2, goals={goals!r})"]
    conn.close()
    run(RunSpec(f"{PLANNERS}:straight", {"goals": goals}, observation="depth"), cs[:1], str(tmp_path))
    conn = sqlite3.connect(os.path.join(str(tmp_path), DB_NAME))
    assert conn.execute("SELECT count(*) FROM experiments").fetchone()[0] == 2


def test_depth_mode_without_views_is_a_failure_not_a_crash(tmp_path):
    cs, goals = cases(2)
    run(RunSpec(f"{PLANNERS}:straight", {"goals": goals}), cs, str(tmp_path))
    assert [r["failure"] for r in rows(str(tmp_path))] == ["no_view", "no_view"]


def test_a_planner_that_cannot_be_built_stops_the_run_and_leaves_nothing(tmp_path):
    cs, goals = cases(1)
    fresh = tmp_path / "fresh"
    with pytest.raises(RunError, match="missing model file"):
        run(RunSpec(f"{PLANNERS}:broken", observation="mesh"), cs, str(fresh))
    assert not fresh.exists()  # no results file, no folder
    # into a folder with results: neither an experiment nor a planner configuration is added
    run(RunSpec(f"{PLANNERS}:straight", {"goals": goals}, observation="mesh"), cs, str(tmp_path))
    for broken in (RunSpec(f"{PLANNERS}:broken", observation="mesh"),
                   RunSpec(f"{PLANNERS}:broken", observation="mesh", timeout=5.0)):  # a new experiment
        with pytest.raises(RunError, match="missing model file"):
            run(broken, cs, str(tmp_path))
    conn = sqlite3.connect(os.path.join(str(tmp_path), DB_NAME))
    assert conn.execute("SELECT count(*) FROM experiments").fetchone()[0] == 1
    assert conn.execute("SELECT count(*) FROM plannerConfigs").fetchone()[0] == 1
    assert conn.execute("SELECT count(*) FROM sessions").fetchone()[0] == 1


def test_view_choice_is_deterministic_and_bounded():
    a = choose_views(4, 2, seed=0, problem=7)
    assert a == choose_views(4, 2, seed=0, problem=7) and len(a) == 2 and set(a) <= {0, 1, 2, 3}
    assert choose_views(1, 3, seed=0, problem=7) == [0]
    assert len({tuple(choose_views(4, 1, seed=0, problem=j)) for j in range(40)}) == 4


def test_bad_settings_are_rejected():
    with pytest.raises(ValueError, match="observation"):
        RunSpec("linear", observation="lidar")
    with pytest.raises(ValueError, match="views"):
        RunSpec("linear", views=0)


def test_a_planner_past_the_memory_limit_fails_as_memory(tmp_path):
    cs, goals = cases(2)
    spec = RunSpec(f"{PLANNERS}:greedy", {"goals": goals}, observation="mesh", timeout=30.0)
    run(spec, cs, str(tmp_path), memory_limit=1.5 * 2**30)
    got = {r["problem"]: r for r in rows(str(tmp_path))}
    assert got[0]["failure"] == "memory" and "MemoryError" in got[0]["failure_detail"]
    assert got[1]["failure"] == ""  # the worker goes on
