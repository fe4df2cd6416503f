"""Difficulty in the report: the expert's own run says which stages it needed (its phases), the dataset's
labels count only where they are its expert's, "unknown" where nothing says; the tail tables per set."""

import json

import numpy as np
import pytest

from benchmark.columns import load_columns
from benchmark.difficulty import FAILED, FIRST, MORE, UNKNOWN, effort, labels_are_experts
from benchmark.results import ResultsDB
from benchmark.tables import sections
from datagen.planning.expert import ExpertConfig, solve
from datagen.robot.model import default_robot
from datagen.world.scene import Cuboid, Scene
from datagen.world.types import Problem

ROBOT = default_robot()
# a wall between start and goal, as tests/test_expert.py has it: straight-line seeds solve it, so do BIT*'s
WALL = Scene.from_primitives("test", [Cuboid(np.array([0.5, 0.0, 0.3]), np.array([0.3, 0.05, 0.6]))])
START = np.array([-0.8, 0.3, 0.0, -1.8, 0.0, 2.1, 0.7])
GOAL = np.array([0.8, 0.3, 0.0, -1.8, 0.0, 2.1, 0.7])
PROBLEM = Problem(scene=0, start_q=START, goal_pose=ROBOT.ee_pose(GOAL), goal_q=GOAL, goal_ik=GOAL[None],
                  origin="base")


@pytest.mark.parametrize("config, use_graph, accept, stages, verdict", [
    (ExpertConfig(), True, None, ["goal IK", "attempt 1"], FIRST),
    (ExpertConfig(attempts=0), True, None, ["goal IK", "graph"], MORE),
    (ExpertConfig(attempts=2), False, lambda t: (False, "jerk"), ["goal IK", "attempt 1", "attempt 2"], FAILED),
])
def test_the_expert_says_which_stages_it_ran(config, use_graph, accept, stages, verdict):
    res = solve(PROBLEM, WALL, np.random.default_rng(0), config, accept=accept, use_graph=use_graph)
    assert list(res.phase_times) == stages
    assert all(t >= 0 for t in res.phase_times.values()) and sum(res.phase_times.values()) <= res.solve_time
    assert effort(res.trajectory is not None, "" if res.trajectory is not None else "no_solution",
                  json.dumps(res.phase_times)) == verdict


def test_effort_from_a_run():
    assert effort(True, "", json.dumps({"perception": 0.1, "goal IK": 0.01, "attempt 1": 0.2})) == FIRST
    assert effort(True, "", json.dumps({"attempt 1": 0.2, "attempt 2": 0.3})) == MORE
    assert effort(False, "timeout", "") == FAILED
    assert effort(False, "no_view", "") == UNKNOWN  # never planned: nothing to say
    assert effort(True, "", json.dumps({"perception": 0.1})) == UNKNOWN  # a run of code that kept no stages


def store_attrs(path: str, config: dict) -> str:
    """A store's root attributes only: all :func:`labels_are_experts` reads."""
    import zarr

    zarr.open_group(path, mode="w").attrs["config"] = config
    return path


# problem -> (expert: solved, failure, stages), (linear: solved, collision), (mine: success, time); even
# problems are cubby, odd tabletop; the dataset's label says BIT* for 3 only
EXPERT = {0: (True, "", ["attempt 1"]), 1: (True, "", ["attempt 1", "attempt 2"]),
          2: (True, "", ["attempt 1", "graph"]), 3: (False, "no_solution", []), 4: (True, "", ["attempt 1"]),
          5: (False, "no_view", [])}
LINEAR = {0: (True, False), 1: (True, True), 2: (True, True), 3: (True, True), 4: (True, False), 5: (False, False)}
MINE = {0: (True, 0.01), 1: (True, 0.02), 2: (False, 0.03), 3: (True, 0.04), 4: (True, 0.05), 5: (True, 0.06)}


def results(folder: str, dataset: str, with_expert: bool = True) -> str:
    setup = {"dataset": dataset, "split": "all", "observation": "mesh"}
    with ResultsDB(folder) as db:
        eid = db.experiment_id("d all [mesh]", setup, 30.0, 0, "mesh")
        for name, rows in (("expert", EXPERT), ("linear", LINEAR), ("mine", MINE)):
            if name == "expert" and not with_expert:
                continue
            pid = db.planner_id(name, {"planner": name, "planner_args": {}})
            for p, row in rows.items():
                r = {"problem": p, "scene_kind": "cubby" if p % 2 == 0 else "tabletop", "graph_planner": p == 3}
                if name == "expert":
                    solved, failure, stages = row
                    r.update(solved=solved, success=solved, failure=failure, time=0.1 if solved else None,
                             phase_times=json.dumps({"perception": 0.0, "goal IK": 0.01, **{s: 0.05 for s in stages}}))
                elif name == "linear":
                    r.update(solved=row[0], collision=row[1], success=row[0] and not row[1], time=0.001,
                             failure="collision" if row[1] else "" if row[0] else "no_solution")
                else:
                    r.update(solved=True, success=row[0], time=row[1], failure="" if row[0] else "collision")
                db.add_run(eid, pid, r)
    return folder


def tables_of(folder: str) -> dict:
    (_, got), *_ = sections(load_columns([folder]))
    return {t.title: t for t in got}


def test_difficulty_from_the_experts_own_run_and_the_tail_per_set(tmp_path):
    store = store_attrs(str(tmp_path / "imported.zarr"), {"import": {"format": "moveit"}})
    got = tables_of(results(str(tmp_path / "res"), store))
    by = got["By difficulty: success · mean plan time"]
    assert by.header == ["planner", "expert: first attempt (n=2)", "expert: more attempts or BIT* (n=2)",
                         "expert: no plan (n=1)", "expert: unknown (n=1)", "straight line collides (n=3)",
                         "straight line free (n=2)"]  # linear made no line for problem 5: neither
    # mine: first attempt 0, 4 (0.01, 0.05 s); more 1 (0.02 s) and 2 (failed); no plan 3; unknown 5
    assert by.rows[2] == ["mine", "100.0 % · 0.030 s", "50.0 % · 0.020 s", "100.0 % · 0.040 s", "100.0 % · 0.060 s",
                          "66.7 % · 0.030 s", "100.0 % · 0.030 s"]
    assert "the expert's effort from its expert [mesh] run here" in by.note
    tail = got["Tail: the expert needed more than its first attempt, by set"]
    assert tail.header == ["planner", "tabletop (n=1)", "cubby (n=1)", "all (n=2)"]
    assert tail.rows[2] == ["mine", "100.0 % · 0.020 s", "0.0 % · – s", "50.0 % · 0.020 s"]
    line = got["Tail: the straight line collides, by set"]
    assert line.header == ["planner", "tabletop (n=2)", "cubby (n=1)", "all (n=3)"]
    # against the expert (0.1 s on each of its successes): mine on the problems both solved (0, 1, 4), on the
    # expert's tail (1) and where the line collides (1)
    speed = got["Plan time against expert"]
    mine = dict(zip(speed.header, next(r for r in speed.rows if r[0] == "mine")))
    assert mine["mean, both solved"] == "×3.75 (n=3)"
    assert mine["mean, both solved: the expert's tail"] == mine["mean, both solved: straight line collides"] == \
        "×5.00 (n=1)"


def test_without_an_expert_run_only_an_experts_labels_say(tmp_path):
    imported = store_attrs(str(tmp_path / "imported.zarr"), {"import": {"format": "robometrics"}})
    own = store_attrs(str(tmp_path / "own.zarr"), {"scenes": 8})
    assert (labels_are_experts(imported), labels_are_experts(own), labels_are_experts(str(tmp_path / "no"))) == \
        (False, True, None)
    by = tables_of(results(str(tmp_path / "a"), imported, with_expert=False))["By difficulty: success · mean plan time"]
    assert by.header[1] == "expert: unknown (n=6)" and "an imported store's labels are not an expert's" in by.note
    got = tables_of(results(str(tmp_path / "b"), own, with_expert=False))
    by = got["By difficulty: success · mean plan time"]
    assert by.header[1:3] == ["dataset's expert: straight-line seeds (n=5)", "dataset's expert: needed BIT* (n=1)"]
    assert "the dataset's expert labels" in by.note
    assert got["Tail: the expert needed more than its first attempt, by set"].header == \
        ["planner", "tabletop (n=1)", "all (n=1)"]
