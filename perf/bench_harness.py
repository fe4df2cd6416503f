"""seeder-bench overhead: what the runner and the ground-truth scoring add per problem on top of planning."""

import tempfile
import time

import numpy as np

from benchmark.cases import Case
from benchmark.recording import RunSpec
from benchmark.runner import run
from benchmark.scoring import score_plan
from datagen.collision.groundtruth import GroundTruthChecker
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.world.scene import Cuboid, Scene
from datagen.world.types import Problem
from perf import bench


class _Replay:
    """Answers instantly with a line to a goal configuration: planning costs nothing."""

    def __init__(self, goals: dict):
        self.goals = goals

    def plan(self, query):
        return np.linspace(query.start_q, self.goals[query.problem], 32), 0.08


def replay(goals: dict):
    """A planner that costs nothing (for the overhead figure)."""
    return _Replay({int(k): np.asarray(v) for k, v in goals.items()})


def _cases(n: int) -> tuple[list[Case], dict]:
    """``n`` problems in a tabletop-like scene of 12 boxes, each a ~1 rad joint-space move."""
    rng = np.random.default_rng(0)
    robot = default_robot()
    boxes = [Cuboid(np.array([0.8, 0.0, 0.1]), np.array([0.8, 1.2, 0.2]))]
    boxes += [Cuboid(np.array([rng.uniform(0.5, 1.1), rng.uniform(-0.5, 0.5), 0.25]), rng.uniform(0.05, 0.12, 3))
              for _ in range(11)]
    scene = Scene.from_primitives("tabletop", boxes)
    cases, goals = [], {}
    for j in range(n):
        goal = NEUTRAL_Q + rng.uniform(-0.4, 0.4, 7)
        p = Problem(0, NEUTRAL_Q.copy(), robot.ee_pose(goal), goal, goal[None], "base")
        cases.append(Case(j, p, scene, (), "tabletop", False))
        goals[j] = goal.tolist()
    return cases, goals


@bench("bench_overhead")
def bench_overhead():
    """Per-problem cost of the harness (IPC, timing, SQLite) + ground-truth scoring, from the difference of
    a short and a long run with a planner that costs nothing (start-up and warm-up cancel out)."""
    small, large = 5, 65
    cases, goals = _cases(large)
    spec = RunSpec("perf.bench_harness:replay", {"goals": goals}, observation="mesh", timeout=30.0)
    walls = {}
    for n in (small, large):
        ts = []
        for _ in range(5):
            with tempfile.TemporaryDirectory() as out:
                t0 = time.perf_counter()
                run(spec, cases, out, limit=n)
                ts.append(time.perf_counter() - t0)
        walls[n] = float(np.median(ts))
    per_problem = (walls[large] - walls[small]) / (large - small)
    robot = default_robot()
    checker = GroundTruthChecker(cases[0].scene, robot)
    lines = [(np.linspace(NEUTRAL_Q, goals[c.index], 32), c.problem.goal_pose) for c in cases]
    score_plan(checker, robot, lines[0][0], 0.08, lines[0][1])  # warm-up
    each = []
    for q, goal in lines:  # the same plans the runs scored
        t0 = time.perf_counter()
        score_plan(checker, robot, q, 0.08, goal)
        each.append(time.perf_counter() - t0)
    scoring = float(np.median(each))
    return {"median_s": per_problem, "n": large - small, "scoring_s": scoring,
            "harness_s": per_problem - scoring, "target_s": 0.020, "ratio": per_problem / 0.020}
