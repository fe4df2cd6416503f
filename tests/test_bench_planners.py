"""The built-in `linear` planner through the real runner from a rendered depth view: perception is
timed apart, and ground truth judges the result."""

import json
import os
import sqlite3

import numpy as np
import pytest

from benchmark.cases import Case
from benchmark.recording import RunSpec
from benchmark.results import DB_NAME, decode_trajectory
from benchmark.runner import run
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.world.scene import Cuboid, Scene
from datagen.world.types import Problem, View
from render.cameras import intrinsics, look_at
from render.depth import DepthRenderer

SCENE = Scene.from_primitives("tabletop", [Cuboid(np.array([0.75, 0.0, 0.1]), np.array([0.5, 0.8, 0.2]))])


def case() -> Case:
    robot = default_robot()
    goal_q = NEUTRAL_Q + np.array([0.4, 0.2, 0.0, 0.2, 0.0, -0.1, 0.0])
    K = intrinsics(128)
    T = look_at(np.array([1.6, 0.6, 1.0]), np.array([0.6, 0.0, 0.2]))
    view = View(DepthRenderer(128).render(SCENE, K, T), K, T)
    p = Problem(0, NEUTRAL_Q.copy(), robot.ee_pose(goal_q), goal_q, goal_q[None], "base")
    return Case(0, p, SCENE, (view,), "tabletop", False)


def test_linear_plans_from_depth_with_perception_timed_apart(tmp_path):
    c = case()
    assert np.mean(c.views[0].depth > 0) > 0.05  # the camera sees the table
    run(RunSpec("linear", observation="depth", timeout=60.0), [c], str(tmp_path))
    conn = sqlite3.connect(os.path.join(tmp_path, DB_NAME))
    success, failure, t, total, phases, err, dt, n, blob = conn.execute(
        "SELECT success, failure, time, total_time, phase_times, translation_error_mm, dt, n_waypoints, trajectory "
        "FROM runs JOIN run_details ON runid = id").fetchone()
    # the straight line leaves rest at full speed; choose_dt times it executed from rest, so the ground
    # truth accepts its limits, at a step longer than its constant interior speed alone would need
    assert (success, failure) == (1, ""), failure
    step = np.abs(np.diff(decode_trajectory(blob, n), axis=0)).max(0)
    assert dt > 1.5 * np.max(step / default_robot().limits.velocity)
    assert err < 0.1  # IK meets 0.1 mm
    # the ESDF build is perception: inside total time, outside plan time
    perception = json.loads(phases)["perception"]
    assert perception > 0 and t == pytest.approx(total - perception)


@pytest.mark.parametrize("planner, detail", [
    ("expert", r"start in collision for the planning model \(world, link hulls: penetration [0-9.]+ mm\)"),
    ("bitstar", r"start in collision for the planning model \(world, link hulls: penetration [0-9.]+ mm\)"),
    ("linear", r"no valid goal IK \([0-9]+ solutions, 0 valid; the first is in collision for the planning model .*"),
])
def test_failures_say_why(tmp_path, planner, detail):
    import re

    robot = default_robot()
    c = case()
    if planner == "linear":  # the goal inside the table: every IK solution collides
        pose = robot.ee_pose(c.problem.goal_q).copy()
        pose[:3] = [0.7, 0.0, 0.12]
        c = Case(0, Problem(0, NEUTRAL_Q.copy(), pose, c.problem.goal_q, c.problem.goal_ik, "base"), SCENE,
                 c.views, "tabletop", False)
    else:  # the start reaches into the table
        start = np.array([0.0, 0.9, 0.0, -1.2, 0.0, 2.1, 0.7])
        c = Case(0, Problem(0, start, c.problem.goal_pose, c.problem.goal_q, c.problem.goal_ik, "base"), SCENE,
                 c.views, "tabletop", False)
    run(RunSpec(planner, observation="mesh", timeout=60.0), [c], str(tmp_path))
    conn = sqlite3.connect(os.path.join(tmp_path, DB_NAME))
    failure, why = conn.execute("SELECT failure, failure_detail FROM run_details").fetchone()
    assert failure == "no_solution"
    assert re.fullmatch(detail, why), why
