"""The built-in `linear` planner through the real runner from a rendered depth view: perception is
timed apart, and ground truth judges the result."""

import json
import os
import sqlite3

import numpy as np
import pytest

from benchmark.cases import Case
from benchmark.recording import RunSpec
from benchmark.results import DB_NAME
from benchmark.runner import run
from datagen.robot import NEUTRAL_Q, default_robot
from datagen.scene import Cuboid, Scene
from datagen.types import Problem, View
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
    success, failure, t, total, phases, err = conn.execute(
        "SELECT success, failure, time, total_time, phase_times, translation_error_mm FROM runs").fetchone()
    assert (success, failure) == (1, ""), failure
    assert err < 0.1  # IK meets 0.1 mm
    # the ESDF build is perception: inside total time, outside plan time
    perception = json.loads(phases)["perception"]
    assert perception > 0 and t == pytest.approx(total - perception)
