"""Trajectories a planner hands the scorer: far outside the limits, or swinging wildly, they cost a
bounded number of checked configurations (counted, not timed)."""

import numpy as np
import pytest

from benchmark.scoring import score_plan
from datagen.collision.groundtruth import MAX_DENSE, GroundTruthChecker
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.world.scene import Cuboid, Scene

ROBOT = default_robot()


@pytest.fixture
def fk_configs(monkeypatch):
    """The configurations every forward-kinematics call evaluates, as a list of batch sizes."""
    sizes, real = [], ROBOT.fk
    monkeypatch.setattr(ROBOT, "fk", lambda q, *a, **k: sizes.append(len(np.atleast_2d(q))) or real(q, *a, **k))
    return sizes


def _jump(distance):
    """Waypoint 0 at rest in the limits, every later one ``distance`` rad away on every joint."""
    q = np.repeat(NEUTRAL_Q[None], 32, 0)
    q[1:] += distance
    return q


def test_far_outside_the_limits_costs_what_the_limit_crossing_costs(fk_configs):
    hand = ROBOT.ee_matrix(NEUTRAL_Q)[:3, 3]
    gt = GroundTruthChecker(Scene.from_primitives("box", [Cuboid(hand + [0.3, 0, 0], np.full(3, 0.05))]))
    counts = []
    for distance in (10.0, 1000.0):
        fk_configs.clear()
        score = score_plan(gt, ROBOT, _jump(distance), 0.1, ROBOT.ee_pose(NEUTRAL_Q))
        assert (score.failure, score.waypoint) == ("joint_limits", 1.0)
        counts.append(sum(fk_configs))
    # the dense check stops where the first segment leaves the limits: however far its end lies
    assert counts[0] == counts[1] <= 2 * MAX_DENSE


def test_a_collision_before_the_limit_crossing_is_still_found_on_that_segment():
    q_mid = NEUTRAL_Q.copy()
    hand = ROBOT.ee_matrix(q_mid + [1.0, 0, 0, 0, 0, 0, 0])[:3, 3]
    gt = GroundTruthChecker(Scene.from_primitives("board", [Cuboid(hand, np.array([0.05, 0.05, 0.05]))]))
    q = np.stack([q_mid, q_mid + [1000.0, 0, 0, 0, 0, 0, 0]])  # sweeps through the board, then far out
    res = gt.check_trajectory(q)
    exit_fraction = (ROBOT.limits.upper[0] - q_mid[0]) / 1000.0
    assert res.reason == "collision" and 0 < res.waypoint < exit_fraction


def test_a_wild_swing_inside_the_limits_stops_at_the_budget(fk_configs):
    swing = np.repeat(NEUTRAL_Q[None], 32, 0)  # joint 1 from end to end at every step
    swing[:, 0] = np.where(np.arange(32) % 2, ROBOT.limits.upper[0], ROBOT.limits.lower[0]) * 0.999
    res = GroundTruthChecker(Scene.from_primitives("empty")).check_trajectory(swing)
    assert res.reason == "too_long" and 1 <= res.waypoint < 31
    assert sum(fk_configs) <= MAX_DENSE + len(swing)
    # the part that fits is checked as before: its prefix passes
    assert GroundTruthChecker(Scene.from_primitives("empty")).check_trajectory(swing[: int(res.waypoint) + 1]).ok
