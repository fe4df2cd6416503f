"""Robot model: FK against pybullet, Jacobians against finite differences, limits against the URDF
and the datasheet, the right_gripper frame against MπNet's own problems, bad input."""

import os
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as pb
import pytest
import yaml

from datagen.robot.model import (
    NEUTRAL_Q,
    Robot,
    check_q,
    default_robot,
    hand_to_right_gripper,
    right_gripper_to_hand,
)
from datagen.robot.transforms import matrix_to_quat, quat_angle

ROBOT = default_robot()
LIM = ROBOT.limits
DATA = os.path.join(os.path.dirname(__file__), "data")


def random_q(rng, n):
    return rng.uniform(LIM.lower, LIM.upper, (n, 7))


def test_fk_matches_pybullet_on_1000_configurations():
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(ROBOT.urdf, useFixedBase=True, physicsClientId=cid)
        infos = [pb.getJointInfo(body, i, physicsClientId=cid)
                 for i in range(pb.getNumJoints(body, physicsClientId=cid))]
        arm = [i[0] for i in infos if i[2] == pb.JOINT_REVOLUTE]
        for i in infos:
            if i[2] == pb.JOINT_PRISMATIC:
                pb.resetJointState(body, i[0], ROBOT.finger_width, physicsClientId=cid)
        links = {i[12].decode(): i[0] for i in infos}
        assert set(links) | {"panda_link0"} == set(ROBOT.names)
        q = random_q(np.random.default_rng(0), 1000)
        frames = ROBOT.fk(q)
        pos_err, rot_err = 0.0, 0.0
        for n in range(len(q)):
            for j, v in zip(arm, q[n]):
                pb.resetJointState(body, j, v, physicsClientId=cid)
            for name, li in links.items():
                p, quat = pb.getLinkState(body, li, computeForwardKinematics=True, physicsClientId=cid)[4:6]
                T = frames[n, ROBOT.index[name]]
                pos_err = max(pos_err, np.abs(T[:3, 3] - p).max())
                x, y, z, w = quat
                rot_err = max(rot_err, quat_angle(matrix_to_quat(T[:3, :3]), np.array([w, x, y, z])))
        assert pos_err < 1e-6 and rot_err < 1e-6, (pos_err, rot_err)
        assert np.allclose(frames[:, ROBOT.index["panda_link0"]], np.eye(4))
    finally:
        pb.disconnect(cid)


def test_fk_keeps_leading_axes():
    q = random_q(np.random.default_rng(1), 12).reshape(3, 4, 7)
    assert ROBOT.fk(q).shape == (3, 4, len(ROBOT.names), 4, 4)
    np.testing.assert_allclose(ROBOT.fk(q)[1, 2], ROBOT.fk(q[1, 2]))
    assert ROBOT.ee_pose(q).shape == (3, 4, 7)


def rotation_log(R):
    """Rotation vectors of ``R (..., 3, 3)`` (angles well below pi)."""
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1) / 2
    s = np.linalg.norm(w, axis=-1, keepdims=True)
    angle = np.arctan2(s, (np.trace(R, axis1=-2, axis2=-1)[..., None] - 1) / 2)
    return w * np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 1.0)


def test_ee_jacobian_matches_finite_differences():
    q = random_q(np.random.default_rng(2), 20)
    J = ROBOT.ee_jacobian(q)
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        Tp, Tm = ROBOT.ee_matrix(q + dq), ROBOT.ee_matrix(q - dq)
        v = (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * h)
        w = rotation_log(Tp[:, :3, :3] @ np.swapaxes(Tm[:, :3, :3], -1, -2)) / (2 * h)
        np.testing.assert_allclose(J[:, :3, j], v, atol=1e-7)
        np.testing.assert_allclose(J[:, 3:, j], w, atol=1e-7)


def test_point_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    q = random_q(rng, 10)
    link = np.array([ROBOT.index[n] for n in ("panda_link2", "panda_link5", "panda_hand", "panda_leftfinger")])
    local = rng.uniform(-0.1, 0.1, (len(link), 3))

    def points(q):
        T = ROBOT.fk(q)[:, link]
        return (T[..., :3, :3] @ local[..., None])[..., 0] + T[..., :3, 3]

    J = ROBOT.point_jacobian(ROBOT.fk(q), link, points(q))
    assert J.shape == (10, len(link), 3, 7)
    h = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        np.testing.assert_allclose(J[..., j], (points(q + dq) - points(q - dq)) / (2 * h), atol=1e-7)
    # link2 does not move with joints 3..7
    assert np.all(J[:, 0, :, 2:] == 0)


def test_limits_match_the_urdf_and_the_datasheet():
    root = ET.parse(ROBOT.urdf).getroot()
    lower, upper, vel = [], [], []
    for j in root.findall("joint"):
        if j.get("type") == "revolute":
            sc, lim = j.find("safety_controller"), j.find("limit")
            lower.append(float(sc.get("soft_lower_limit")))
            upper.append(float(sc.get("soft_upper_limit")))
            vel.append(float(lim.get("velocity")))
    np.testing.assert_array_equal(LIM.lower, lower)
    np.testing.assert_array_equal(LIM.upper, upper)
    np.testing.assert_array_equal(LIM.velocity, vel)
    # Franka Emika Panda datasheet / FCI documentation, "robot and interface specifications"
    np.testing.assert_allclose(LIM.lower, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    np.testing.assert_allclose(LIM.upper, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    np.testing.assert_allclose(LIM.velocity, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(LIM.acceleration, [15, 7.5, 10, 12.5, 15, 20, 20])
    np.testing.assert_allclose(LIM.jerk, [7500, 3750, 5000, 6250, 7500, 10000, 10000])
    assert LIM.within(NEUTRAL_Q) and not LIM.within(NEUTRAL_Q + [3, 0, 0, 0, 0, 0, 0])


def test_right_gripper_conversion():
    # identity hand: right_gripper 0.1 m along the hand's z, turned 180 deg about z (wxyz 0 0 0 1)
    rg = hand_to_right_gripper(np.array([0, 0, 0, 1.0, 0, 0, 0]))
    np.testing.assert_allclose(rg[:3], [0, 0, 0.1], atol=1e-12)
    assert quat_angle(rg[3:], np.array([0, 0, 0, 1.0])) < 1e-9
    # hand rotated 90 deg about x: its z points along -y in the base frame
    c = np.cos(np.pi / 4)
    rg = hand_to_right_gripper(np.array([0.5, 0, 0.3, c, c, 0, 0]))
    np.testing.assert_allclose(rg[:3], [0.5, -0.1, 0.3], atol=1e-12)
    # round trip on random poses
    rng = np.random.default_rng(4)
    poses = ROBOT.ee_pose(random_q(rng, 50))
    back = right_gripper_to_hand(hand_to_right_gripper(poses))
    np.testing.assert_allclose(back[:, :3], poses[:, :3], atol=1e-12)
    assert quat_angle(back[:, 3:], poses[:, 3:]).max() < 1e-9


def test_right_gripper_matches_mpinets_own_problems():
    """MπNet wrote each goal in both frames and the IK solution it used: all three must agree."""
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # the C parser reads the 340 kB files 10x faster
    with open(os.path.join(DATA, "mpinets_sample.yaml")) as fh:
        rg_sets = yaml.load(fh, Loader=loader)
    with open(os.path.join(DATA, "mpinets_sample_panda_hand.yaml")) as fh:
        hand_sets = yaml.load(fh, Loader=loader)
    n = 0
    for name, problems in rg_sets.items():
        for p_rg, p_hand in zip(problems, hand_sets[name]):
            rg = np.r_[p_rg["goal_pose"]["position_xyz"], p_rg["goal_pose"]["quaternion_wxyz"]]
            hand = np.r_[p_hand["goal_pose"]["position_xyz"], p_hand["goal_pose"]["quaternion_wxyz"]]
            ours = right_gripper_to_hand(rg)
            assert np.abs(ours[:3] - hand[:3]).max() < 1e-6 and quat_angle(ours[3:], hand[3:]) < 1e-5
            fk = ROBOT.ee_pose(np.asarray(p_hand["goal_ik"][0]))
            # MπNet's IK solutions are accurate to ~1 mm / ~0.1 deg
            assert np.abs(fk[:3] - hand[:3]).max() < 2e-3 and quat_angle(fk[3:], hand[3:]) < np.radians(1)
            n += 1
    assert n > 50


def test_bad_input_raises_clear_errors(tmp_path):
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        ROBOT.fk(np.zeros(6))
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        ROBOT.ee_jacobian(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="NaN"):
        ROBOT.fk(np.array([0, 0, 0, np.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        check_q(NEUTRAL_Q, batch=True)
    with pytest.raises(ValueError, match=r"xyz \+ wxyz"):
        hand_to_right_gripper(np.zeros(6))
    with pytest.raises(FileNotFoundError, match="URDF not found"):
        Robot(str(tmp_path / "missing.urdf"))
    # a URDF whose meshes are missing parses, and names the missing mesh when meshes are needed
    urdf = tmp_path / "panda.urdf"
    shutil.copy(ROBOT.urdf, urdf)
    robot = Robot(str(urdf))
    np.testing.assert_allclose(robot.fk(NEUTRAL_Q), ROBOT.fk(NEUTRAL_Q))
    with pytest.raises(FileNotFoundError, match="collision mesh of panda_link0"):
        _ = robot.collision_meshes
