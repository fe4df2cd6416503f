"""Optimizer, seeds and time steps: costs against finite differences, convergence, limits at the chosen dt."""

import numpy as np
import pytest

from datagen.collision.groundtruth import GroundTruthChecker
from datagen.planning.optimizer import PIN, Objective, OptimizerConfig, jitter, linear_seeds, optimize, seed_profile
from datagen.planning.timing import DT_BOUNDS, choose_dt, required_dt, retime, toppra_duration
from datagen.robot.derivatives import finite_differences
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.robot.transforms import quat_angle
from datagen.world.scene import Scene

ROBOT = default_robot()
START = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.7])
GOAL_Q = np.array([0.8, 0.3, 0.2, -1.5, 0.1, 2.0, 0.3])


def test_linear_seeds_rest_at_both_ends():
    seeds = linear_seeds(START, np.stack([GOAL_Q, NEUTRAL_Q]))
    assert seeds.shape == (2, 32, 7)
    assert np.allclose(seeds[:, :PIN], START) and np.allclose(seeds[0, -PIN:], GOAL_Q)
    v, a, _ = finite_differences(seeds, 0.05)
    assert np.allclose(v[:, [0, 1, -2, -1]], 0) and np.allclose(a[:, [0, -1]], 0)
    # the path is the straight line: every waypoint is start + s (goal - start) with s = the profile
    s = seed_profile()
    assert np.allclose(seeds[0], START + s[:, None] * (GOAL_Q - START))
    assert np.all(np.diff(s) >= 0) and s[0] == 0 and s[-1] == 1


def test_jitter_keeps_end_blocks_and_is_reproducible():
    seeds = linear_seeds(START, GOAL_Q[None])
    a = jitter(seeds, 5, np.random.default_rng(3))
    b = jitter(seeds, 5, np.random.default_rng(3))
    assert a.shape == (5, 32, 7) and np.array_equal(a, b)
    assert np.allclose(a[:, :PIN], START) and np.allclose(a[:, -PIN:], GOAL_Q)
    assert np.abs(a[:, 10:20] - seeds[:, 10:20]).max() > 0.05


@pytest.mark.parametrize("pin, jerk_cap, dt", [(PIN, None, None), (1, 40.0, np.array([0.05, 0.08]))])
def test_objective_gradient_matches_finite_differences(pin, jerk_cap, dt):
    """Default layout, and the re-optimization's: one waypoint held at each end, a jerk hinge, per-seed dt."""
    rng = np.random.default_rng(0)
    cfg = OptimizerConfig(w_collision=0.0, bound_margin=0.2, velocity_fraction=0.05, jerk_cap=jerk_cap)  # hinges active
    pose = ROBOT.ee_pose(GOAL_Q)
    obj = Objective(ROBOT, START[None], pose[None], [None], np.zeros(2, int), cfg, 32, dt, pin)
    x = linear_seeds(START, np.stack([GOAL_Q + 0.1, GOAL_Q - 0.2]))
    x = np.concatenate([x[:, pin:-pin], x[:, -1:]], axis=1) + rng.normal(0, 0.05, (2, 33 - 2 * pin, 7))
    seed = np.arange(2)
    f, g, _ = obj.cost(x, seed)
    h = 1e-6
    for k in rng.choice(x[0].size, 25, replace=False):
        e = np.zeros(x[0].size)
        e[k] = h
        e = e.reshape(x.shape[1:])
        num = (obj.cost(x + e, seed)[0] - obj.cost(x - e, seed)[0]) / (2 * h)
        assert np.allclose(num, g.reshape(2, -1)[:, k], rtol=1e-4, atol=1e-4 * np.abs(g).max())


def test_optimizer_reaches_goal_pose_in_free_space():
    """Seeds aim at wrong configurations; only the pose cost pulls the last waypoint to the goal."""
    pose = ROBOT.ee_pose(GOAL_Q)
    seeds = linear_seeds(START, np.stack([GOAL_Q + 0.15, GOAL_Q - 0.1]))
    cfg = OptimizerConfig(w_collision=0.0)
    obj = Objective(ROBOT, START[None], pose[None], [None], np.zeros(2, int), cfg, 32)
    x0 = np.concatenate([seeds[:, PIN:-PIN], seeds[:, -1:]], axis=1)
    f0 = obj.cost(x0, np.arange(2))[0]
    res = optimize(seeds, START, pose, None, cfg)
    assert np.all(res.finite) and np.all(res.cost < 0.1 * f0)
    # independent check of the reported errors with FK
    final = ROBOT.ee_pose(res.q[:, -1])
    assert np.allclose(np.linalg.norm(final[:, :3] - pose[:3], axis=1), res.position_error)
    assert np.all(res.position_error < 1e-3)
    assert np.all(np.degrees(quat_angle(final[:, 3:], pose[3:])) < 0.5)
    assert np.allclose(res.q[:, :PIN], START) and np.allclose(res.q[:, -PIN:], res.q[:, -1:])
    assert np.all(ROBOT.limits.within(res.q))


def test_seeds_that_end_off_the_goal_reach_it_in_50_iterations():
    """Learned seeds end centimetres and tens of degrees off the goal (no IK): here 9–35 cm and 8–47°.
    Preconditioning the goal block at zero pose error, or a rotation weight of 2e3, left 5 to 10 of
    these 12 seeds outside the tolerance after 50 iterations."""
    pose = ROBOT.ee_pose(GOAL_Q)
    ends = GOAL_Q + np.random.default_rng(0).normal(0.0, 0.2, (12, 7))
    res = optimize(linear_seeds(START, ends), START, pose, None, OptimizerConfig(w_collision=0.0, iterations=50))
    assert np.all(res.position_error < 0.005) and np.all(np.degrees(res.rotation_error) < 2.86)


def test_optimizer_batches_several_problems():
    """Two problems in one call give the same answer as each alone."""
    other_start, other_goal = NEUTRAL_Q, GOAL_Q - np.array([1.2, 0.2, 0, 0.3, 0, 0, 0])
    poses = ROBOT.ee_pose(np.stack([GOAL_Q, other_goal]))
    seeds = np.concatenate([linear_seeds(START, GOAL_Q[None] + 0.1), linear_seeds(other_start, other_goal[None])])
    cfg = OptimizerConfig(w_collision=0.0, iterations=30)
    both = optimize(seeds, np.stack([START, other_start]), poses, [None, None], cfg, problem=np.array([0, 1]))
    alone = optimize(seeds[1:], other_start, poses[1], None, cfg)
    assert np.allclose(both.q[1], alone.q[0]) and np.allclose(both.q[0, 0], START)


def test_optimizer_rejects_bad_input():
    seeds = linear_seeds(START, GOAL_Q[None])
    pose = ROBOT.ee_pose(GOAL_Q)
    with pytest.raises(ValueError, match=r"seeds of shape \(B>=1, T>=7, 7\)"):
        optimize(seeds[0], START, pose, None)
    bad = seeds.copy()
    bad[0, 5, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        optimize(bad, START, pose, None)
    with pytest.raises(ValueError, match="problem indices"):
        optimize(seeds, np.stack([START, START]), np.stack([pose, pose]), [None, None])


def test_smoothness_cost_of_a_pinned_trajectory_is_unchanged_by_the_rest_states():
    """The costs take a trajectory executed from rest to rest; with PIN equal waypoints at each end the
    added windows are at rest, so the cost is the plain sum over the waypoints."""
    from datagen.planning.optimizer import _smoothness_hessian

    Q = linear_seeds(START, GOAL_Q[None])[0] + np.concatenate(
        [np.zeros((PIN, 7)), np.random.default_rng(2).normal(0, 0.05, (32 - 2 * PIN, 7)), np.zeros((PIN, 7))])
    Q[-PIN:] = Q[-1]
    w_acc, w_jerk = 30.0, 3.0
    plain = w_acc * np.sum(np.diff(Q, 2, axis=0) ** 2) + w_jerk * np.sum(np.diff(Q, 3, axis=0) ** 2)
    assert np.isclose(0.5 * np.sum(Q * (_smoothness_hessian(32, w_acc, w_jerk) @ Q)), plain)
    # one waypoint held: leaving rest is costed (the padded windows are not at rest)
    line = np.linspace(START, GOAL_Q, 32)
    unpadded = w_acc * np.sum(np.diff(line, 2, axis=0) ** 2) + w_jerk * np.sum(np.diff(line, 3, axis=0) ** 2)
    assert 0.5 * np.sum(line * (_smoothness_hessian(32, w_acc, w_jerk) @ line)) > unpadded + 1e-3


def test_a_shorter_dt_gives_a_faster_trajectory_within_the_limits():
    """Re-optimized with its hinges at half its step (one waypoint held at each end), the same seed
    ends at a shorter dt, and the limits hold at that dt executed from rest to rest."""
    far = START + np.array([2.4, 0.6, 0.0, 0.8, 0.0, 0.0, 0.5])  # a long move: velocity binds
    pose = ROBOT.ee_pose(far)
    cfg = OptimizerConfig(w_collision=0.0, iterations=60)
    first = optimize(linear_seeds(START, far[None]), START, pose, None, cfg)
    fast = optimize(first.q, START, pose, None, OptimizerConfig(w_collision=0.0, iterations=60, velocity_fraction=0.95,
                                                                  jerk_cap=150.0),
                    dt=0.5 * first.dt, pin=1)
    assert fast.dt[0] < 0.8 * first.dt[0]
    assert fast.position_error[0] < 1e-3 and np.allclose(fast.q[0, 0], START)
    gt = GroundTruthChecker(Scene.from_primitives("empty"))
    assert gt.check_trajectory(fast.q[0], dt=float(fast.dt[0]), rest_to_rest=True).ok
    with pytest.raises(ValueError, match="pin must lie"):
        optimize(first.q, START, pose, None, cfg, pin=0)
    with pytest.raises(ValueError, match="positive time steps"):
        optimize(first.q, START, pose, None, cfg, dt=np.array([0.0]))


def test_plateau_profile_and_resample():
    from datagen.planning.timing import plateau_profile, plateau_resample

    s = plateau_profile(32, 0.25)
    assert s[0] == 0 and np.isclose(s[-1], 1) and np.all(np.diff(s) >= 0)
    # at rest at both ends: velocity, acceleration and jerk of leaving rest are small against the plateau
    v = np.diff(s)
    assert v[0] < 0.01 * v.max() and np.isclose(v.max(), 1 / 31 / 0.75, rtol=0.05)  # peak 1/(1-ramp) of the mean
    with pytest.raises(ValueError, match="ramp"):
        plateau_profile(32, 0.7)
    far = START + np.array([2.4, 0.6, 0.1, 0.8, 0.1, 0.1, 0.5])
    seed = linear_seeds(START, far[None])[0]
    r = plateau_resample(seed, ROBOT.limits, 0.25)
    assert np.allclose(r[[0, -1]], seed[[0, -1]])
    # still on the line: every waypoint is start + s (goal - start) with the same s for all joints
    frac = (r - START) / (far - START)
    assert np.allclose(frac, frac[:, :1])
    # a long move is velocity-bound: the plateau's lower peak speed shortens it (1.875 / (1/0.75) ≈ 1.4×)
    assert required_dt(r, ROBOT.limits) < 0.8 * required_dt(seed, ROBOT.limits)


def test_choose_dt_just_meets_limits():
    lim = ROBOT.limits
    rng = np.random.default_rng(1)
    q = linear_seeds(START, GOAL_Q[None] + 0.5)[0] + 0.002 * rng.normal(size=(32, 7))
    dt = float(choose_dt(q, lim))
    v, a, j = finite_differences(q, dt)
    ratio = max((np.abs(v) / lim.velocity).max(), (np.abs(a) / lim.acceleration).max(),
                (np.abs(j) / lim.jerk).max())
    assert DT_BOUNDS[0] < dt < DT_BOUNDS[1] and 0.999 < ratio <= 1.0
    # the ground-truth limit check agrees, and fails at a 2 % shorter step
    gt = GroundTruthChecker(Scene.from_primitives("empty"))
    assert gt.check_trajectory(q, dt=dt).ok
    assert not gt.check_trajectory(q, dt=0.98 * dt).ok
    # executed from rest to rest: a line leaving rest at full speed needs a longer step than its interior
    line = np.linspace(START, GOAL_Q, 32)
    dt_line = float(choose_dt(line, lim))
    v, a, j = finite_differences(line, 1.0)
    assert np.max(np.abs(v) / lim.velocity) < dt_line < DT_BOUNDS[1]
    assert gt.check_trajectory(line, dt=dt_line, rest_to_rest=True).ok
    assert not gt.check_trajectory(line, dt=0.98 * dt_line, rest_to_rest=True).ok
    # a trajectory that barely moves is clamped to the shortest step
    assert choose_dt(np.repeat(START[None], 32, 0), lim) == DT_BOUNDS[0]
    assert required_dt(np.stack([q, q]), lim).shape == (2,)
    with pytest.raises(ValueError, match=r"\(\.\.\., T, 7\)"):
        required_dt(q[:, :6], lim)


def test_toppra_duration_and_retime_respect_limits():
    lim = ROBOT.limits
    # one joint moving 1 rad, rest to rest: bang-bang acceleration bound T >= 2 sqrt(D / a), and D / v
    path = np.repeat(START[None], 5, 0)
    path[:, 0] += np.linspace(0.0, 1.0, 5)
    duration = toppra_duration(path, lim)
    a, v = lim.acceleration[0], lim.velocity[0]
    t_acc = v / a  # trapezoid: accelerate to v, cruise, decelerate
    exact = 1.0 / v + t_acc
    assert exact - 1e-3 <= duration <= exact * 1.03
    q, dt = retime(path, lim)
    assert q.shape == (32, 7) and np.allclose(q[[0, -1]], path[[0, -1]])
    assert dt * 31 >= duration - 1e-9
    gt = GroundTruthChecker(Scene.from_primitives("empty"))
    assert gt.check_trajectory(q, dt=dt).ok
    assert toppra_duration(np.repeat(START[None], 4, 0), lim) == 0.0


def test_stopping_at_vertices_stays_on_the_path_and_within_the_limits():
    from datagen.planning.timing import stop_at_vertices

    lim = ROBOT.limits
    rng = np.random.default_rng(0)
    path = START + np.cumsum(np.concatenate([np.zeros((1, 7)), rng.uniform(-0.4, 0.4, (5, 7))]), axis=0)
    q, dt = stop_at_vertices(path, lim, n=128)
    # every vertex is a waypoint, in order, and every waypoint lies on its segment of the polyline
    at = [int(np.argmin(np.abs(q - v).max(axis=1))) for v in path]
    assert np.abs(q[at] - path).max() < 1e-12 and np.all(np.diff(at) > 0) and at[0] == 0 and at[-1] == len(q) - 1
    for k in range(len(path) - 1):
        seg = q[at[k]:at[k + 1] + 1]
        d = path[k + 1] - path[k]
        t = (seg - path[k]) @ d / (d @ d)
        np.testing.assert_allclose(seg, path[k] + t[:, None] * d, atol=1e-12)
        assert np.all(np.diff(t) >= -1e-12)  # forward along the segment
    # at rest at each inner vertex: the steps on either side are the smallest of their segments
    steps = np.abs(np.diff(q, axis=0)).max(axis=1)
    for k in at[1:-1]:
        assert steps[k - 1] < 0.05 * steps.max() and steps[k] < 0.05 * steps.max()
    assert 120 <= len(q) <= 140 and required_dt(q, lim) <= dt
    assert GroundTruthChecker(Scene.from_primitives("empty")).check_trajectory(q, dt=dt).ok
    with pytest.raises(ValueError, match="path"):
        stop_at_vertices(path[:1], lim)
