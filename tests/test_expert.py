"""The expert solver end to end on hand-built scenes: accepted trajectories re-checked independently,
the graph-planner label, infeasible problems ending as "unsolved: ..." quickly, bad input."""

import re
import time

import numpy as np
import pytest

from datagen.collision.groundtruth import GroundTruthChecker
from datagen.planning.expert import ExpertConfig, approach_seeds, densify, score, solve
from datagen.planning.timing import DT_BOUNDS
from datagen.robot.derivatives import at_rest, finite_differences
from datagen.robot.model import default_robot
from datagen.robot.transforms import quat_angle
from datagen.world.scene import Cuboid, Scene
from datagen.world.types import Problem

ROBOT = default_robot()
WALL = Scene.from_primitives("test", [Cuboid(np.array([0.5, 0.0, 0.3]), np.array([0.3, 0.05, 0.6]))])
START = np.array([-0.8, 0.3, 0.0, -1.8, 0.0, 2.1, 0.7])
GOAL = np.array([0.8, 0.3, 0.0, -1.8, 0.0, 2.1, 0.7])


def _problem(start=START, goal=GOAL, pose=None):
    pose = ROBOT.ee_pose(goal) if pose is None else pose
    return Problem(scene=0, start_q=start, goal_pose=pose, goal_q=goal, goal_ik=goal[None], origin="base")


def _accept(scene):
    return GroundTruthChecker(scene).accepts


def _independently_valid(scene, traj, pose):
    """Ground truth at a finer step than acceptance used, limits at the stored dt executed from rest to
    rest, pose by FK."""
    assert traj.q.shape == (32, 7) and np.all(np.isfinite(traj.q))
    assert DT_BOUNDS[0] <= traj.dt <= DT_BOUNDS[1]
    check = GroundTruthChecker(scene).check_trajectory(traj.q, dt=traj.dt, max_step=0.002, rest_to_rest=True)
    assert check.ok, check
    final = ROBOT.ee_pose(traj.q[-1])
    assert np.linalg.norm(final[:3] - pose[:3]) <= 0.005
    assert np.degrees(quat_angle(final[3:], pose[3:])) <= 2.86


def test_expert_solves_around_a_wall_from_linear_seeds():
    prob = _problem()
    res = solve(prob, WALL, np.random.default_rng(0), accept=_accept(WALL))
    assert res.reason == "" and res.trajectory is not None and not res.graph_planner
    assert np.allclose(res.trajectory.q[0], START) and res.iterations > 0 and res.solve_time > 0
    _independently_valid(WALL, res.trajectory, prob.goal_pose)
    # reproducible from the generator
    again = solve(prob, WALL, np.random.default_rng(0), accept=_accept(WALL))
    assert np.array_equal(res.trajectory.q, again.trajectory.q)


def test_the_accepted_trajectory_is_re_optimized_to_a_shorter_duration():
    """The re-optimization at a shorter dt keeps every check the first solution passed and ends sooner
    than the first solution's minimum-jerk-like timing; max jerk stays near its cap."""
    prob = _problem()
    first = solve(prob, WALL, np.random.default_rng(0), ExpertConfig(retime_scales=()), accept=_accept(WALL))
    fast = solve(prob, WALL, np.random.default_rng(0), accept=_accept(WALL))
    assert first.trajectory is not None and fast.trajectory is not None
    _independently_valid(WALL, fast.trajectory, prob.goal_pose)
    assert fast.trajectory.dt < 0.85 * first.trajectory.dt
    # it leaves rest from its first waypoint (the first solution holds three): the padded windows move
    assert not np.allclose(fast.trajectory.q[1], START)
    jerk = np.abs(finite_differences(at_rest(fast.trajectory.q), fast.trajectory.dt)[2]).max()
    assert jerk < 1.5 * ExpertConfig().retime_jerk


def test_expert_solves_its_own_ik_when_the_problem_has_none():
    """The benchmark's use: no IK comes with the problem, no ground truth judges."""
    prob = Problem(scene=0, start_q=START, goal_pose=ROBOT.ee_pose(GOAL), goal_q=np.full(7, np.nan),
                   goal_ik=np.zeros((0, 7)), origin="base")
    res = solve(prob, WALL, np.random.default_rng(0))
    assert res.trajectory is not None, res.reason
    _independently_valid(WALL, res.trajectory, prob.goal_pose)


def test_expert_from_bitstar_seeds_is_labelled_graph():
    prob = _problem()
    res = solve(prob, WALL, np.random.default_rng(1), ExpertConfig(attempts=0), accept=_accept(WALL))
    assert res.trajectory is not None and res.graph_planner and res.trajectory.graph_planner
    _independently_valid(WALL, res.trajectory, prob.goal_pose)


def test_acceptance_rejection_is_reported():
    res = solve(_problem(), WALL, np.random.default_rng(0), ExpertConfig(attempts=1),
                accept=lambda traj: (False, "jerk"), use_graph=False)
    assert res.trajectory is None and res.reason.startswith("unsolved: ") and "ground truth: jerk" in res.reason


def test_infeasible_problems_end_unsolved_quickly():
    rng = np.random.default_rng(0)
    inside = np.array([0.0, 0.5, 0.0, -1.2, 0.0, 1.8, 0.7])  # the arm reaches into the wall
    t0 = time.perf_counter()
    res = solve(_problem(start=inside), WALL, rng)
    assert res.trajectory is None
    assert re.fullmatch(r"unsolved: start in collision for the planning model \(world, link hulls: penetration "
                        r"[0-9.]+ mm\)", res.reason), res.reason
    far = ROBOT.ee_pose(GOAL).copy()
    far[:3] = [2.0, 0.0, 0.5]
    res = solve(_problem(pose=far), WALL, rng)
    assert res.reason == "unsolved: goal out of reach"
    beyond = START.copy()
    beyond[3] = 0.5
    reason = solve(_problem(start=beyond), WALL, rng).reason
    assert reason.startswith("unsolved: start outside the joint limits (joint 4 at 0.5000 rad"), reason
    assert time.perf_counter() - t0 < 2.0


def test_bad_problem_input():
    bad = _problem()
    with pytest.raises(ValueError, match="NaN"):
        solve(Problem(0, np.full(7, np.nan), bad.goal_pose, GOAL, GOAL[None], "base"), WALL, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"start_q \(7,\) and goal_pose \(7,\)"):
        solve(Problem(0, START[:6], bad.goal_pose, GOAL, GOAL[None], "base"), WALL, np.random.default_rng(0))
    with pytest.raises(ValueError, match="unit length"):
        solve(Problem(0, START, np.r_[bad.goal_pose[:3], 2, 0, 0, 0], GOAL, GOAL[None], "base"), WALL,
              np.random.default_rng(0))


def test_densify_and_score():
    q = np.stack([np.zeros(7), np.r_[0.05, np.zeros(6)], np.r_[0.05, 0.02, np.zeros(5)]])
    d = densify(q, 0.01)
    assert np.abs(np.diff(d, axis=0)).max() <= 0.01 + 1e-12 and len(d) == 5 + 2 + 1
    assert np.allclose(d[[0, 5, -1]], q)
    # a slower or jerkier trajectory scores worse; pose error breaks ties
    line = np.linspace(0, 1, 32)[:, None] * np.ones(7)
    base = score(line[None], np.array([0.05]), np.zeros(1), np.zeros(1))
    assert score(line[None], np.array([0.06]), np.zeros(1), np.zeros(1)) > base
    assert score(line[None], np.array([0.05]), np.full(1, 0.001), np.zeros(1)) > base


def test_approach_seeds_pass_a_pre_goal_behind_the_hand():
    goals = np.stack([GOAL, START])
    seeds = approach_seeds(ROBOT, START, goals, 0.1)
    assert seeds.shape == (2, 32, 7) and np.allclose(seeds[:, 0], START) and np.allclose(seeds[:, -1], goals)
    T_goal = ROBOT.ee_matrix(goals)
    T = ROBOT.ee_matrix(seeds)  # (2, 32, 4, 4)
    # some waypoint is the pre-goal: 10 cm back along the goal's hand z, same orientation
    back = T_goal[:, None, :3, 3] - 0.1 * T_goal[:, None, :3, 2]
    k = np.argmin(np.linalg.norm(T[..., :3, 3] - back, axis=-1), axis=1)
    assert np.all(np.linalg.norm(T[[0, 1], k, :3, 3] - back[:, 0], axis=-1) < 1e-3)
    assert np.all(np.degrees(quat_angle(ROBOT.ee_pose(seeds[[0, 1], k])[:, 3:], ROBOT.ee_pose(goals)[:, 3:])) < 0.5)
