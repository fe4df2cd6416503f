"""BIT* fallback: solves around a wall the straight line hits, is reproducible, bounded in time,
survives a crash of its worker; path shortcutting and arc-length resampling."""

import os
import signal
import time

import numpy as np

from datagen.collision.planning import PlanningChecker
from datagen.planning.bitstar import GRACE_S, plan_bitstar, resample_path, shortcut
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
