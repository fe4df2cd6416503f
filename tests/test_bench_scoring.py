"""Scoring against ground truth, checked with independent references: pybullet contacts for where a
trajectory first hits an obstacle, hand-computed goal offsets, jerk from rest to rest, path lengths
and duration."""

import re

import numpy as np
import pybullet as pb
import pytest

from benchmark.scoring import (
    DELTA,
    DELTA_LOOSE,
    Thresholds,
    failure_detail,
    max_jerk,
    path_length_joint_rad,
    path_length_orientation_rad,
    path_length_position_m,
    pose_errors,
    score_plan,
)
from datagen.collision.groundtruth import GroundTruthChecker
from datagen.planning.optimizer import linear_seeds
from datagen.robot.model import NEUTRAL_Q, default_robot, urdf_path
from datagen.robot.transforms import matrix_to_pose, pose_to_matrix, rotation_about
from datagen.world.scene import Cuboid, Scene

ROBOT = default_robot()
# Joint 1 sweeps the hand along a circle of radius ~0.31 m at z ~ 0.59 m (FK of NEUTRAL_Q).
SWEEP = np.linspace(NEUTRAL_Q, NEUTRAL_Q + [1.2, 0, 0, 0, 0, 0, 0], 32)
BOX = Cuboid(np.array([0.31 * np.cos(0.6), 0.31 * np.sin(0.6), 0.59]), np.array([0.05, 0.05, 0.05]))


def pybullet_first_contact(q: np.ndarray, box: Cuboid) -> int:
    """First waypoint of ``q (T, 7)`` where pybullet finds the arm touching ``box``."""
    cid = pb.connect(pb.DIRECT)
    try:
        arm = pb.loadURDF(urdf_path(), useFixedBase=True, physicsClientId=cid)
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(box.dims / 2).tolist(), physicsClientId=cid)
        body = pb.createMultiBody(0, shape, basePosition=box.center.tolist(), physicsClientId=cid)
        joints = {pb.getJointInfo(arm, i, physicsClientId=cid)[1].decode(): i
                  for i in range(pb.getNumJoints(arm, physicsClientId=cid))}
        for name in ("panda_finger_joint1", "panda_finger_joint2"):
            pb.resetJointState(arm, joints[name], ROBOT.finger_width, physicsClientId=cid)
        for k, qk in enumerate(q):
            for j in range(7):
                pb.resetJointState(arm, joints[f"panda_joint{j + 1}"], qk[j], physicsClientId=cid)
            pb.performCollisionDetection(physicsClientId=cid)
            if pb.getClosestPoints(arm, body, 0.0, physicsClientId=cid):
                return k
        return -1
    finally:
        pb.disconnect(cid)


def pybullet_contacts(q: np.ndarray, box: Cuboid) -> dict[str, float]:
    """Links of the arm at ``q (7,)`` that pybullet finds touching ``box``: name -> penetration [mm]."""
    cid = pb.connect(pb.DIRECT)
    try:
        arm = pb.loadURDF(urdf_path(), useFixedBase=True, physicsClientId=cid)
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(box.dims / 2).tolist(), physicsClientId=cid)
        body = pb.createMultiBody(0, shape, basePosition=box.center.tolist(), physicsClientId=cid)
        info = [pb.getJointInfo(arm, i, physicsClientId=cid) for i in range(pb.getNumJoints(arm, physicsClientId=cid))]
        joints = {j[1].decode(): j[0] for j in info}
        for name in ("panda_finger_joint1", "panda_finger_joint2"):
            pb.resetJointState(arm, joints[name], ROBOT.finger_width, physicsClientId=cid)
        for j in range(7):
            pb.resetJointState(arm, joints[f"panda_joint{j + 1}"], q[j], physicsClientId=cid)
        pb.performCollisionDetection(physicsClientId=cid)
        out = {}
        for c in pb.getClosestPoints(arm, body, 0.0, physicsClientId=cid):
            link = info[c[3]][12].decode()
            out[link] = max(out.get(link, 0.0), -1000 * c[8])
        return out
    finally:
        pb.disconnect(cid)


def checker(*cuboids) -> GroundTruthChecker:
    return GroundTruthChecker(Scene.from_primitives("cubby", list(cuboids)), ROBOT)


def test_trajectory_through_an_obstacle_is_a_collision_at_the_right_waypoint():
    k = pybullet_first_contact(SWEEP, BOX)
    assert 0 < k < 31  # the fixture really crosses the box, and not at the ends
    s = score_plan(checker(BOX), ROBOT, SWEEP, 0.1, ROBOT.ee_pose(SWEEP[-1]))
    assert (s.failure, s.collision, s.success, s.success_loose) == ("collision", True, False, False)
    assert k - 1 < s.waypoint <= k + 0.05  # dense check finds the contact between waypoints k-1 and k
    assert s.penetration_mm >= 0


def test_a_collision_says_which_link_hit_which_obstacle_where_and_how_deep():
    s = score_plan(checker(BOX), ROBOT, SWEEP, 0.1, ROBOT.ee_pose(SWEEP[-1]))
    m = re.fullmatch(r"(\w+) hits cuboid 0 at waypoint (\d+\.\d), (\d+\.\d) mm deep", failure_detail(s))
    assert m, failure_detail(s)
    w = s.contact_waypoint
    k = int(w)
    at = SWEEP[k] + (w - k) * (SWEEP[k + 1] - SWEEP[k])
    touching = pybullet_contacts(at, BOX)
    # pybullet's link is the one named; its depth agrees within its collision margin (< 1 mm here); the
    # path moves on into the box, so the named depth is the first contact's, not the deepest
    assert m.group(1) in touching and float(m.group(2)) == round(w, 1) == round(s.waypoint, 1)
    assert abs(touching[m.group(1)] - s.penetration_mm) < 1.0 and s.penetration_mm > 0
    assert pybullet_contacts(SWEEP[k + 1], BOX)[m.group(1)] > touching[m.group(1)] + 1.0


def test_failure_details_of_limits_and_goals():
    s = score_plan(checker(BOX), ROBOT, SWEEP, 0.02, ROBOT.ee_pose(SWEEP[-1]))
    assert re.fullmatch(r"acceleration exceeded at waypoint 1\.0; panda_\w+ hits cuboid 0 at waypoint \d+\.\d, "
                        r"\d+\.\d mm deep", failure_detail(s))
    goal = ROBOT.ee_pose(SWEEP[-1]) + np.array([0.006, 0, 0, 0, 0, 0, 0])
    assert failure_detail(score_plan(checker(), ROBOT, SWEEP, 0.1, goal)) == \
        "hand 6.0 mm, 0.00° from the goal (δ 5 mm, 2.86°)"
    assert failure_detail(score_plan(checker(), ROBOT, SWEEP, 0.1, ROBOT.ee_pose(SWEEP[-1]))) == ""


def test_a_path_through_an_obstacle_is_a_collision_even_past_an_earlier_limit_failure():
    # at dt = 0.02 s the sweep leaves rest at 1.94 rad/s: acceleration 97 rad/s² at waypoint 1 comes
    # first, yet the path still crosses the box further on
    k = pybullet_first_contact(SWEEP, BOX)
    s = score_plan(checker(BOX), ROBOT, SWEEP, 0.02, ROBOT.ee_pose(SWEEP[-1]))
    assert k > 1 and (s.failure, s.waypoint) == ("acceleration", 1.0)
    assert s.collision and s.penetration_mm > 0
    assert not score_plan(checker(), ROBOT, SWEEP, 0.02, ROBOT.ee_pose(SWEEP[-1])).collision


def test_goal_six_mm_off_fails_four_mm_passes():
    free = checker()
    end = ROBOT.ee_matrix(SWEEP[-1])
    for off_mm, ok in ((6.0, False), (4.0, True)):
        goal = matrix_to_pose(end) + np.array([off_mm / 1000 / np.sqrt(2), off_mm / 1000 / np.sqrt(2), 0, 0, 0, 0, 0])
        s = score_plan(free, ROBOT, SWEEP, 0.1, goal)
        assert s.translation_error_mm == pytest.approx(off_mm, abs=1e-6)
        assert s.success is ok and s.success_loose  # both are within δ' = 1 cm
        assert s.failure == ("" if ok else "goal_translation")


def test_orientation_threshold_and_custom_thresholds():
    free = checker()
    end = ROBOT.ee_matrix(SWEEP[-1])
    for deg, ok in ((3.0, False), (2.5, True)):
        T = end.copy()
        T[:3, :3] = end[:3, :3] @ rotation_about("x", np.radians(deg))
        s = score_plan(free, ROBOT, SWEEP, 0.1, matrix_to_pose(T))
        assert s.orientation_error_deg == pytest.approx(deg, abs=1e-6)
        assert s.success is ok and s.failure == ("" if ok else "goal_orientation")
    lax = score_plan(free, ROBOT, SWEEP, 0.1, matrix_to_pose(T) + [0.007, 0, 0, 0, 0, 0, 0],
                     thresholds=Thresholds(8.0, 5.0))
    assert lax.success


def test_jerk_and_motion_time_match_hand_computed_values():
    # q1(t) = c t^3 has third derivative 6c; backward differences of a cubic are exact.
    dt, c, T = 0.05, 0.2, 32
    t = dt * np.arange(T)
    q = np.repeat(NEUTRAL_Q[None], T, 0)
    q[:, 0] += c * t**3
    assert max_jerk(q, dt, rest_to_rest=False) == pytest.approx(6 * c, rel=1e-6)
    # as executed the arm stops dead at the end: held at Q = q[-1] after P = q[-2], R = q[-3], the two
    # third differences (R, P, Q, Q) and (P, Q, Q, Q) are -2Q + 3P - R and Q - P; the start leaves rest
    # smoothly (a cubic from 0: windows c and 5c, under 6c)
    Q, P, R = (c * t[k] ** 3 for k in (-1, -2, -3))
    stop = max(abs(-2 * Q + 3 * P - R), abs(Q - P)) / dt**3
    assert stop > 6 * c and max_jerk(q, dt) == pytest.approx(stop, rel=1e-9)
    s = score_plan(checker(), ROBOT, q, dt, ROBOT.ee_pose(q[-1]))
    assert s.max_jerk == pytest.approx(stop, rel=1e-9)
    # stopping dead from 3c t² = 1.44 rad/s within one step breaks joint 1's acceleration limit there
    assert 3 * c * t[-1] ** 2 / dt > ROBOT.limits.acceleration[0]
    assert (s.success, s.failure, s.waypoint) == (False, "acceleration", T - 1)
    assert s.max_jerk_interior == pytest.approx(6 * c, rel=1e-6)
    assert s.motion_time == pytest.approx((T - 1) * dt)
    # toppra's time-optimal duration respects the velocity limit: at least distance / vmax
    assert c * t[-1] ** 3 / ROBOT.limits.velocity[0] <= s.optimal_time < s.motion_time


def test_a_constant_velocity_plan_is_scored_leaving_and_reaching_rest():
    # v = 1 rad/s on joint 1 from the first waypoint: leaving rest takes v/dt = 20 rad/s² (> 15) and a
    # jerk of v/dt² (the windows (q0, q0, q0, q1) and (q0, q0, q1, q2)); between waypoints, none
    dt, v, T = 0.05, 1.0, 32
    q = np.repeat(NEUTRAL_Q[None], T, 0)
    q[:, 0] += v * dt * np.arange(T)
    assert max_jerk(q, dt, rest_to_rest=False) == pytest.approx(0.0, abs=1e-6)
    assert max_jerk(q, dt) == pytest.approx(v / dt**2, rel=1e-9)
    free = checker()
    assert free.check_trajectory(q, dt=dt).ok  # the interior alone is within every limit
    s = score_plan(free, ROBOT, q, dt, ROBOT.ee_pose(q[-1]))
    assert v / dt > ROBOT.limits.acceleration[0]
    assert (s.failure, s.waypoint, s.success, s.success_loose) == ("acceleration", 1.0, False, False)
    assert s.max_jerk == pytest.approx(v / dt**2, rel=1e-9) and s.max_jerk_interior < 1e-6


def test_padding_leaves_a_pinned_trajectory_unchanged():
    # cuRobo-style ends: the first and last three waypoints equal, so every added window is at rest
    q = linear_seeds(NEUTRAL_Q, (NEUTRAL_Q + 0.4)[None])[0]
    assert np.all(q[:3] == q[0]) and np.all(q[-3:] == q[-1])
    assert max_jerk(q, 0.1) == max_jerk(q, 0.1, rest_to_rest=False) > 0


def test_path_lengths_match_hand_computed_values():
    # joint space: 0.3 rad on joint 1, then 0.4 rad on joint 2 -> 0.7 rad; batched (2, T, 7) -> (2,)
    q = np.stack([NEUTRAL_Q, NEUTRAL_Q + [0.3, 0, 0, 0, 0, 0, 0], NEUTRAL_Q + [0.3, 0.4, 0, 0, 0, 0, 0]])
    np.testing.assert_allclose(path_length_joint_rad(np.stack([q, q[::-1]])), [0.7, 0.7], atol=1e-12)
    # poses: 1 m along x, then 2 m along y; turns about z of 30° then 60° more; the last quaternion
    # negated (the same rotation): no step
    def quat_z(deg):
        h = np.radians(deg) / 2
        return [np.cos(h), 0, 0, np.sin(h)]

    poses = np.array([[0, 0, 0, *quat_z(0)], [1, 0, 0, *quat_z(30)], [1, 2, 0, *quat_z(90)],
                      [1, 2, 0, *(-np.array(quat_z(90)))]], float)
    assert path_length_position_m(poses) == pytest.approx(3.0)
    assert path_length_orientation_rad(poses) == pytest.approx(np.pi / 2)
    # a turn of joint 1 by 1.2 rad: the hand turns 1.2 rad about the vertical, along 31 chords of its circle
    s = score_plan(checker(), ROBOT, SWEEP, 0.1, ROBOT.ee_pose(SWEEP[-1]))
    r = np.hypot(*ROBOT.ee_pose(SWEEP[0])[:2])
    assert s.path_length_joint_rad == pytest.approx(1.2)
    assert s.path_length_orientation_rad == pytest.approx(1.2, abs=1e-9)
    assert s.path_length_position_m == pytest.approx(31 * 2 * r * np.sin(1.2 / 31 / 2), rel=1e-9)


def test_limits_are_checked_at_the_planners_timing():
    free = checker()
    fast = score_plan(free, ROBOT, SWEEP, 0.01, ROBOT.ee_pose(SWEEP[-1]))  # 1.2 rad in 0.31 s > 2.175 rad/s
    assert (fast.failure, fast.success, fast.collision) == ("velocity", False, False)
    assert fast.translation_error_mm < 1e-6  # the goal metrics are still reported


def test_pose_errors_are_batched_and_reject_bad_goals():
    goals = ROBOT.ee_pose(SWEEP)
    shifted = pose_to_matrix(goals)
    shifted[:, 2, 3] += 0.003
    mm, deg = pose_errors(ROBOT, SWEEP, matrix_to_pose(shifted))
    np.testing.assert_allclose(mm, 3.0, atol=1e-9)
    np.testing.assert_allclose(deg, 0.0, atol=1e-5)
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        pose_errors(ROBOT, SWEEP[-1], goals[-1, :3])


def test_paper_thresholds():
    assert (DELTA.translation_mm, DELTA.orientation_deg) == (5.0, 2.86)
    assert (DELTA_LOOSE.translation_mm, DELTA_LOOSE.orientation_deg) == (10.0, 15.0)
    assert not DELTA.met(5.0, 0.0)  # strict
