"""The planning cost in float32 (``cost_dtype``) against float64 (the default) and against independent
references: a numpy evaluation of the cost's definition, and central differences of the float64 cost."""

import numpy as np
import pytest

from datagen.collision.planning import PlanningChecker
from datagen.robot.model import default_robot
from datagen.robot.spheres import load_spheres, sphere_centers
from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.sdf import SceneSDF, primitive_sdf

ACT, SELF_ACT, SELF_W = 0.03, 0.005, 3.0


def _hinge(p, eta):
    p = np.maximum(p, 0.0)
    return np.where(p < eta, p * p / (2 * eta), p - 0.5 * eta)


def _reference_cost(scene, q):
    """The module doc's cost of configurations ``q (N, 7)`` in numpy (numpy FK, primitive SDF, all pairs)."""
    robot, s = default_robot(), load_spheres()
    c = sphere_centers(robot, s, q)
    moving = robot.moved_by[s.link].any(axis=1)
    d = primitive_sdf(scene, c[:, moving].reshape(-1, 3))[0].reshape(len(q), -1) - s.radius[moving]
    a, b = s.self_pairs.T
    own = np.linalg.norm(c[:, a] - c[:, b], axis=-1) - s.radius[a] - s.radius[b]
    return _hinge(ACT - d, ACT).sum(1) + SELF_W * _hinge(SELF_ACT - own, SELF_ACT).sum(1)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(21)
    pos = lambda: rng.uniform([0.1, -0.6, 0.0], [0.8, 0.6, 0.9])  # noqa: E731  (the arm's workspace)
    boxes = [Cuboid(pos(), rng.uniform(0.03, 0.4, 3), rng.normal(size=4)) for _ in range(12)]
    cylinders = [Cylinder(pos(), rng.uniform(0.02, 0.12), rng.uniform(0.05, 0.4), rng.normal(size=4)) for _ in range(5)]
    return Scene.from_primitives("dense", boxes, cylinders)


@pytest.fixture(scope="module")
def trajectories():
    robot = default_robot()
    rng = np.random.default_rng(22)
    return rng.uniform(robot.limits.lower, robot.limits.upper, (6, 9, 7))


@pytest.mark.parametrize("generic", [False, True])
def test_float32_cost_matches_float64_and_the_numpy_definition(scene, trajectories, generic):
    world = SceneSDF(scene) if generic else scene
    f32 = PlanningChecker(world, precise=False, cost_dtype=np.float32)
    f64 = PlanningChecker(world, precise=False)
    q = trajectories.reshape(-1, 7)
    ref = _reference_cost(scene, q)
    assert (ref > 0).mean() > 0.5  # most configurations touch something: the test sees the hinge at work
    c64, g64 = f64.config_cost(q, ACT, SELF_ACT, SELF_W)
    c32, g32 = f32.config_cost(q, ACT, SELF_ACT, SELF_W)
    np.testing.assert_allclose(c64, ref, rtol=1e-12, atol=1e-12)
    # float32 keeps ~7 digits of the clearances (metres of ~1): cost and gradient within 1e-5 relative
    np.testing.assert_allclose(c32, ref, rtol=1e-5, atol=1e-9)
    scale = np.maximum(1.0, np.abs(g64).max(1, keepdims=True))
    assert np.all(np.abs(g32 - g64) <= 1e-5 * scale)
    T32 = f32.trajectory_cost(trajectories, ACT, True, SELF_ACT, SELF_W)
    T64 = f64.trajectory_cost(trajectories, ACT, True, SELF_ACT, SELF_W)
    np.testing.assert_allclose(T32[0], T64[0], rtol=1e-5)
    assert np.all(np.abs(T32[1] - T64[1]) <= 1e-5 * np.maximum(1.0, np.abs(T64[1]).max()))


def test_float32_gradient_matches_finite_differences_of_the_float64_cost(scene, trajectories):
    f32 = PlanningChecker(scene, precise=False, cost_dtype=np.float32)
    f64 = PlanningChecker(scene, precise=False)
    Q = trajectories
    _, grad = f32.trajectory_cost(Q, ACT, True, SELF_ACT, SELF_W)
    rng = np.random.default_rng(23)
    eps, checked = 1e-6, 0
    for b, t, j in zip(*(rng.integers(0, n, 60) for n in Q.shape)):
        Qp, Qm = Q.copy(), Q.copy()
        Qp[b, t, j] += eps
        Qm[b, t, j] -= eps
        fd = (f64.trajectory_cost(Qp, ACT, True, SELF_ACT, SELF_W)[0][b]
              - f64.trajectory_cost(Qm, ACT, True, SELF_ACT, SELF_W)[0][b]) / (2 * eps)
        assert abs(fd - grad[b, t, j]) <= 1e-4 * max(1.0, abs(fd)), (b, t, j, fd, grad[b, t, j])
        checked += fd != 0
    assert checked > 30


def test_cost_dtype_is_float32_or_float64():
    with pytest.raises(ValueError, match="float32 or float64"):
        PlanningChecker(Scene.from_primitives("e"), cost_dtype=np.float16)
