"""BIT* fallback: solves around a wall the straight line hits, is reproducible, bounded in time,
survives a crash of its worker; its lazy edge check (the states of an edge in one batched call) agrees
with checking them one by one, and a solution whose motion fails certification is searched again with
the full check; pre-goals behind the hand are goal states with the motion in appended; path shortcutting
and arc-length resampling."""

import os
import signal
import time

import numpy as np

from datagen.collision.planning import PlanningChecker
from datagen.planning.bitstar import GRACE_S, _run_forked, plan_bitstar, pregoals, resample_path, shortcut
from datagen.planning.expert import densify
from datagen.planning.optimizer import PIN, seed_profile
from datagen.world.scene import Cuboid, Scene

WALL = Scene.from_primitives("test", [Cuboid(np.array([0.5, 0.0, 0.3]), np.array([0.3, 0.05, 0.6]))])
START = np.array([-0.8, 0.3, 0.0, -1.8, 0.0, 2.1, 0.7])
GOAL = np.array([0.8, 0.3, 0.0, -1.8, 0.0, 2.1, 0.7])


def test_bitstar_goes_around_a_wall():
    checker = PlanningChecker(WALL)
    assert checker.config_valid(np.stack([START, GOAL])).all()
    assert not checker.motion_valid(START, GOAL)
    path = plan_bitstar(START, GOAL[None], checker, 5.0, rng=np.random.default_rng(0))
    assert path.shape == (32, 7) and np.all(np.isfinite(path))
    assert np.allclose(path[:PIN], START) and np.allclose(path[-PIN:], GOAL)
    # BIT* checks edges at 0.02 rad steps, so a sphere may graze the wall between two checks: by far
    # less than the straight line's penetration (the path is a seed; the optimizer clears it)
    assert checker.config_distance(densify(path, 0.002)).min() > -0.005
    assert checker.config_distance(densify(np.stack([START, GOAL]), 0.002)).min() < -0.05
    again = plan_bitstar(START, GOAL[None], checker, 5.0, rng=np.random.default_rng(0))
    assert np.array_equal(path, again)  # OMPL's seed comes from the generator


def test_bitstar_without_valid_ends_returns_none():
    checker = PlanningChecker(WALL)
    inside = np.array([0.0, 0.5, 0.0, -1.2, 0.0, 1.8, 0.7])  # reaches into the wall
    assert not checker.config_valid(inside[None])[0]
    t0 = time.perf_counter()
    assert plan_bitstar(inside, GOAL[None], checker, rng=np.random.default_rng(0)) is None
    assert plan_bitstar(START, inside[None], checker, rng=np.random.default_rng(0)) is None
    assert time.perf_counter() - t0 < 1.0


class _CrashingChecker(PlanningChecker):
    """A checker whose worker process dies abruptly (as after a native crash) once BIT* checks an edge."""

    def motion_valid(self, q0, q1, resolution=0.01):
        if os.environ.get("_BITSTAR_PARENT") != str(os.getpid()):
            os.kill(os.getpid(), signal.SIGKILL)
        return super().motion_valid(q0, q1, resolution)

    def motion_states_valid(self, q0, q1, resolution=0.01):
        if os.environ.get("_BITSTAR_PARENT") != str(os.getpid()):
            os.kill(os.getpid(), signal.SIGKILL)
        return super().motion_states_valid(q0, q1, resolution)


def test_bitstar_survives_a_native_crash_and_keeps_its_time_limit():
    os.environ["_BITSTAR_PARENT"] = str(os.getpid())
    t0 = time.perf_counter()
    assert plan_bitstar(START, GOAL[None], _CrashingChecker(WALL), 2.0, rng=np.random.default_rng(0)) is None
    assert time.perf_counter() - t0 < 2.0 + GRACE_S


def test_shortcut_and_resample():
    # an L-shaped detour in free space collapses to the straight segment
    a, b = np.zeros(7), np.ones(7)
    corner = np.array([1.0, 0, 0, 0, 0, 0, 0])
    path = np.stack([a, corner, b])
    short = shortcut(path, lambda p, q: True, np.random.default_rng(0), rounds=5)
    assert np.allclose(short, [a, b])
    # a motion checker that forbids the direct segment keeps the corner
    kept = shortcut(path, lambda p, q: not (np.allclose(p, a) and np.allclose(q, b)), np.random.default_rng(0), 0)
    assert np.allclose(kept, path)
    # resampling by arc length: the points lie on the polyline at the requested fractions, except
    # that the corner itself replaces the nearest sample (so no segment cuts it)
    profile = seed_profile(32)
    out = resample_path(np.stack([a, corner, corner + np.array([0, 1.0, 0, 0, 0, 0, 0])]), profile)
    assert out.shape == (32, 7) and np.allclose(out[0], a) and np.allclose(out[-1, :2], [1, 1])
    assert np.allclose(out[:, 2:], 0) and np.all((out[:, 0] == 1) | (out[:, 1] == 0))  # on the two legs
    at = np.flatnonzero(np.all(np.isclose(out, corner), axis=1))
    assert len(at) == 1
    fraction = (out[:, 0] + out[:, 1]) / 2  # arc length along the legs
    others = np.arange(32) != at[0]
    assert np.allclose(fraction[others], profile[others]) and np.all(np.diff(fraction) >= 0)


def test_edge_states_in_one_call_agree_with_one_by_one():
    """``motion_states_valid`` (the lazy search's edge check) is exactly "every state motion_valid takes is
    config_valid", checked state by state, on random edges grazing the wall (from configurations the
    spheres flag but the precise tier clears), and it is implied by ``motion_valid``."""
    checker = PlanningChecker(WALL)
    lim = checker.robot.limits
    rng = np.random.default_rng(3)
    res = 0.02
    q = START + rng.uniform(0, 1, (3000, 1)) * (GOAL - START) + rng.normal(0, 0.4, (3000, 7))
    q = np.clip(q, lim.lower, lim.upper)
    d = checker.config_distance(q)
    near = q[(d <= 0) & (d > -0.03)]
    near = near[checker.config_valid(near)]
    assert len(near) >= 30
    verdicts = []
    for k in range(60):
        a = near[k % len(near)]
        b = np.clip(a + rng.normal(0.0, 0.15, 7), lim.lower - 0.02, lim.upper + 0.02)
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / res)))
        states = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
        one_by_one = all(checker.config_valid(s[None])[0] for s in states)
        batched = checker.motion_states_valid(a, b, resolution=res)
        assert batched == one_by_one, k
        if checker.motion_valid(a, b, resolution=res):
            assert batched, k
        verdicts.append(batched)
    assert 10 <= sum(verdicts) <= 50  # both answers


class _RejectFirstChecker(PlanningChecker):
    """Refuses the first motion it is asked to certify (the lazy solution's first edge), then checks as usual."""

    calls = 0

    def motion_valid(self, q0, q1, resolution=0.01):
        self.calls += 1
        return self.calls > 1 and super().motion_valid(q0, q1, resolution)


def test_a_solution_that_fails_certification_is_searched_again_with_the_full_check():
    lim = PlanningChecker(WALL).robot.limits
    args = (START, GOAL[None])
    lazy = _run_forked(*args, PlanningChecker(WALL), lim.lower, lim.upper, 5.0, 0.02, 7)
    again = _run_forked(*args, _RejectFirstChecker(WALL), lim.lower, lim.upper, 5.0, 0.02, 7)
    assert lazy is not None and again is not None
    assert not (lazy.shape == again.shape and np.allclose(lazy, again))  # the second search's path
    checker = PlanningChecker(WALL)
    for path in (lazy, again):
        assert np.allclose(path[0], START) and np.allclose(path[-1], GOAL)
        assert all(checker.motion_valid(a, b, resolution=0.02) for a, b in zip(path[:-1], path[1:]))


def test_pregoals_back_the_hand_out_along_its_axis():
    robot = PlanningChecker(WALL).robot
    goals = np.stack([GOAL, START])
    pre = pregoals(robot, goals, 0.1)
    T_goal, T_pre = robot.ee_matrix(goals), robot.ee_matrix(pre)
    want = T_goal[:, :3, 3] - 0.1 * T_goal[:, :3, 2]
    assert np.abs(T_pre[:, :3, 3] - want).max() < 1e-3
    cos = (np.trace(T_goal[:, :3, :3] @ np.swapaxes(T_pre[:, :3, :3], 1, 2), axis1=1, axis2=2) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5


class _ApproachOnlyChecker(PlanningChecker):
    """The goal can be entered only from its pre-goal: any other motion that touches GOAL is refused."""

    pre = None

    def _touches(self, q0, q1):
        ends = (np.allclose(q0, GOAL), np.allclose(q1, GOAL))
        other = q1 if ends[0] else q0
        return any(ends) and not np.allclose(other, self.pre)

    def motion_valid(self, q0, q1, resolution=0.01):
        return not self._touches(q0, q1) and super().motion_valid(q0, q1, resolution)

    def motion_states_valid(self, q0, q1, resolution=0.01):
        return not self._touches(q0, q1) and super().motion_states_valid(q0, q1, resolution)


def test_a_path_to_a_pregoal_goes_in_to_its_goal():
    checker = _ApproachOnlyChecker(WALL)
    checker.pre = pregoals(checker.robot, GOAL[None], 0.1)[0]
    assert checker.motion_valid(checker.pre, GOAL, resolution=0.02)
    lim = checker.robot.limits
    path = _run_forked(START, GOAL[None], checker, lim.lower, lim.upper, 5.0, 0.02, 3, True, checker.pre[None, None])
    assert path is not None and np.allclose(path[0], START)
    assert np.allclose(path[-2], checker.pre) and np.allclose(path[-1], GOAL)
    assert all(checker.motion_valid(a, b, resolution=0.02) for a, b in zip(path[:-1], path[1:]))
    # without the pre-goal the goal cannot be entered at all
    assert _run_forked(START, GOAL[None], checker, lim.lower, lim.upper, 1.0, 0.02, 3) is None
