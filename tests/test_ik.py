"""IK: success on reachable poses checked with FK, limits, distinctness, filters, seeds, bad input."""

import numpy as np
import pytest

from datagen.robot.ik import POS_TOL, ROT_TOL, error_twist, solve_ik, solve_ik_batch
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.robot.transforms import make_transform, quat_angle, rotation_about

ROBOT = default_robot()
LIM = ROBOT.limits


def errors(sols, pose):
    got = ROBOT.ee_pose(sols)
    return np.linalg.norm(got[:, :3] - pose[:3], axis=1), quat_angle(got[:, 3:], pose[3:])


def test_solves_99_percent_of_reachable_poses_to_tolerance():
    rng = np.random.default_rng(np.random.SeedSequence(10))
    poses = ROBOT.ee_pose(rng.uniform(LIM.lower, LIM.upper, (100, 7)))
    sols = solve_ik_batch(ROBOT, poses, rng, n_starts=32, max_solutions=4)
    solved = 0
    for s, pose in zip(sols, poses):
        if len(s) == 0:
            continue
        solved += 1
        dp, dr = errors(s, pose)
        assert dp.max() <= 1e-4 and dr.max() <= np.radians(0.05)
        assert LIM.within(s).all()
        gaps = np.abs(s[:, None] - s[None]).max(-1) + np.eye(len(s))
        assert gaps.min() >= 0.05  # distinct
    assert solved >= 99


def test_single_pose_returns_up_to_max_solutions_and_is_deterministic():
    pose = ROBOT.ee_pose(NEUTRAL_Q)
    a = solve_ik(ROBOT, pose, np.random.default_rng(1), max_solutions=5)
    b = solve_ik(ROBOT, pose, np.random.default_rng(1), max_solutions=5)
    assert a.shape == (5, 7)
    np.testing.assert_array_equal(a, b)
    c = solve_ik(ROBOT, pose, np.random.default_rng(1), max_solutions=1)
    assert c.shape == (1, 7)


def test_valid_filter_sees_only_converged_solutions():
    pose = ROBOT.ee_pose(NEUTRAL_Q)
    seen = []

    def valid(q):
        seen.append(q.copy())
        return q[:, 6] > NEUTRAL_Q[6]

    sols = solve_ik(ROBOT, pose, np.random.default_rng(2), valid=valid)
    assert len(sols) > 0 and np.all(sols[:, 6] > NEUTRAL_Q[6])
    dp, dr = errors(np.concatenate(seen), pose)
    assert dp.max() <= POS_TOL and dr.max() <= ROT_TOL
    assert len(solve_ik(ROBOT, pose, np.random.default_rng(2), valid=lambda q: np.zeros(len(q), bool))) == 0


def test_seed_at_a_solution_comes_first():
    q = np.array([0.3, -0.2, 0.1, -1.9, 0.2, 1.8, -0.4])
    sols = solve_ik(ROBOT, ROBOT.ee_pose(q), np.random.default_rng(3), seeds=q[None] + 1e-4)
    assert np.abs(sols[0] - q).max() < 1e-3


def test_unreachable_pose_gives_no_solution():
    pose = np.array([2.0, 0, 0.5, 1, 0, 0, 0])
    sols = solve_ik(ROBOT, pose, np.random.default_rng(4), n_starts=8, max_iters=30)
    assert sols.shape == (0, 7)


def test_error_twist_hand_computed():
    T = np.eye(4)[None]
    for angle in (0.3, 3.1):
        target = make_transform(rotation_about("z", angle), np.array([0.1, -0.2, 0.3]))[None]
        np.testing.assert_allclose(error_twist(T, target)[0], [0.1, -0.2, 0.3, 0, 0, angle], atol=1e-12)
    # the error is in the base frame: a rotated current pose
    R = rotation_about("x", np.pi / 2)
    T = make_transform(R)[None]
    target = make_transform(rotation_about("y", 0.2) @ R)[None]
    np.testing.assert_allclose(error_twist(T, target)[0, 3:], [0, 0.2, 0], atol=1e-12)


def test_bad_input_raises_clear_errors():
    rng = np.random.default_rng(5)
    pose = ROBOT.ee_pose(NEUTRAL_Q)
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        solve_ik(ROBOT, pose[:6], rng)
    with pytest.raises(ValueError, match=r"\(P, 7\)"):
        solve_ik_batch(ROBOT, pose, rng)
    with pytest.raises(ValueError, match="NaN"):
        solve_ik(ROBOT, np.full(7, np.nan), rng)
    with pytest.raises(ValueError, match="unit norm"):
        solve_ik(ROBOT, np.r_[pose[:3], 2 * pose[3:]], rng)
    with pytest.raises(TypeError, match="Generator"):
        solve_ik(ROBOT, pose, 0)
    with pytest.raises(ValueError, match=r"\(K, 7\)"):
        solve_ik(ROBOT, pose, rng, seeds=NEUTRAL_Q)
    with pytest.raises(ValueError, match=r"\(P=2, K, 7\)"):
        solve_ik_batch(ROBOT, np.stack([pose, pose]), rng, seeds=np.zeros((3, 1, 7)))
    with pytest.raises(ValueError, match=r"valid must return"):
        solve_ik(ROBOT, pose, rng, valid=lambda q: np.ones(len(q) + 1, bool))
