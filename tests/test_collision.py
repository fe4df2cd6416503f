"""The planning checker: analytic SDF against FCL / trimesh / brute force, the fused kernel's FK,
costs and gradients against finite differences, and conservativeness against the mesh ground truth."""

import fcl
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from datagen.collision.planning import PlanningChecker
from datagen.robot.model import NEUTRAL_Q, RETRACT_Q, default_robot
from datagen.robot.spheres import load_spheres, sphere_centers
from datagen.robot.transforms import make_transform, quat_to_matrix
from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.sdf import SceneSDF, WorldSDF, primitive_sdf

QUAT = np.array([0.9, 0.2, -0.3, 0.25]) / np.linalg.norm([0.9, 0.2, -0.3, 0.25])
BOX = Cuboid(np.array([0.4, -0.1, 0.3]), np.array([0.3, 0.1, 0.2]), QUAT)
CYL = Cylinder(np.array([0.1, 0.3, 0.5]), 0.08, 0.3, QUAT[[0, 3, 1, 2]])


def _random_scene(rng, n_box=(2, 8), n_cyl=(0, 4)) -> Scene:
    def pos():
        return rng.uniform([-0.8, -0.8, -0.1], [0.8, 0.8, 1.0])

    cubs = [Cuboid(pos(), rng.uniform(0.02, 0.4, 3), rng.normal(size=4)) for _ in range(rng.integers(*n_box))]
    cyls = [Cylinder(pos(), rng.uniform(0.02, 0.15), rng.uniform(0.02, 0.4), rng.normal(size=4))
            for _ in range(rng.integers(*n_cyl))]
    return Scene.from_primitives("random", cubs, cyls)


def _fcl_distance(geom, center, quat, points):
    obj = fcl.CollisionObject(geom, fcl.Transform(quat_to_matrix(quat), center))
    out = []
    for p in points:
        probe = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform(p))
        out.append(fcl.distance(obj, probe, fcl.DistanceRequest(), fcl.DistanceResult()))
    return np.array(out)


# ---------------------------------------------------------------------- SDF
def test_sdf_outside_matches_fcl():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.3, 0.9, (400, 3))
    for prim, geom in ((BOX, fcl.Box(*BOX.dims)), (CYL, fcl.Cylinder(CYL.radius, CYL.height))):
        d, _ = primitive_sdf(Scene.from_primitives("t", *([prim], []) if prim is BOX else ([], [prim])), pts)
        out = d > 1e-3
        assert out.sum() > 300
        np.testing.assert_allclose(d[out], _fcl_distance(geom, prim.center, prim.quat, pts[out]), atol=1e-6)


def test_sdf_inside_box_matches_face_planes_and_cylinder_brute_force():
    rng = np.random.default_rng(1)
    box = trimesh.creation.box(BOX.dims, make_transform(quat_to_matrix(BOX.quat), BOX.center))
    pts = rng.uniform(*box.bounds, (3000, 3))
    d, _ = primitive_sdf(Scene.from_primitives("t", [BOX]), pts)
    # inside a convex polytope the signed distance is the largest signed distance to a face plane
    inside = box.contains(pts)
    planes = np.einsum("fk,nfk->nf", box.face_normals, pts[:, None] - box.triangles[None, :, 0])
    assert inside.sum() > 300
    np.testing.assert_allclose(d[inside], planes[inside].max(1), atol=1e-9)
    # cylinder: depth = distance to the nearest of dense surface samples (sign: inside)
    R = quat_to_matrix(CYL.quat)
    local = rng.uniform([-0.08, -0.08, -0.15], [0.08, 0.08, 0.15], (2000, 3))
    local = local[np.hypot(local[:, 0], local[:, 1]) < 0.08]
    pts = local @ R.T + CYL.center
    cyl = trimesh.creation.cylinder(CYL.radius, CYL.height, sections=512,
                                    transform=make_transform(R, CYL.center))
    surface, _ = trimesh.sample.sample_surface(cyl, 200000, seed=0)
    ref = cKDTree(surface).query(pts)[0]
    d, _ = primitive_sdf(Scene.from_primitives("t", [], [CYL]), pts)
    assert np.all(d < 0)
    np.testing.assert_allclose(-d, ref, atol=2.5e-3)


def test_sdf_gradient_matches_finite_differences_and_union_is_min():
    scene = Scene.from_primitives("t", [BOX], [CYL])
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.2, 0.8, (300, 3))
    d, g = primitive_sdf(scene, pts)
    eps = 1e-6
    fd = np.stack([(primitive_sdf(scene, pts + eps * e)[0] - primitive_sdf(scene, pts - eps * e)[0]) / (2 * eps)
                   for e in np.eye(3)], 1)
    smooth = np.abs(fd - g).max(1) < 1e-4  # points on a medial surface (kinks) are rare
    assert smooth.mean() > 0.97
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-9)
    d_box, _ = primitive_sdf(Scene.from_primitives("t", [BOX]), pts)
    d_cyl, _ = primitive_sdf(Scene.from_primitives("t", [], [CYL]), pts)
    np.testing.assert_array_equal(d, np.minimum(d_box, d_cyl))


def test_sdf_empty_scene_and_bad_points():
    d, g = primitive_sdf(Scene.from_primitives("e"), np.zeros((2, 3)))
    assert np.all(np.isinf(d)) and np.all(g == 0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        primitive_sdf(Scene.from_primitives("t", [BOX]), np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        primitive_sdf(Scene.from_primitives("t", [BOX]), np.full((1, 3), np.nan))
    with pytest.raises(TypeError, match="Scene"):
        primitive_sdf("not a scene", np.zeros((1, 3)))
    with pytest.raises(ValueError, match="quaternions must be non-zero"):
        PlanningChecker(Scene.from_primitives("t", [Cuboid(np.zeros(3), np.ones(3), np.zeros(4))]))


# ---------------------------------------------------------------------- checker
@pytest.fixture(scope="module")
def scene():
    return _random_scene(np.random.default_rng(11), n_box=(10, 11), n_cyl=(5, 6))


@pytest.fixture(scope="module")
def checker(scene):
    return PlanningChecker(scene, precise=False)  # the sphere tier itself


def test_kernel_fk_matches_robot_fk(checker):
    robot = default_robot()
    q = np.random.default_rng(3).uniform(robot.limits.lower, robot.limits.upper, (200, 7))
    np.testing.assert_allclose(checker.sphere_centers(q), sphere_centers(robot, checker.spheres, q), atol=1e-12)


def test_config_distance_matches_numpy_reference(scene, checker):
    robot = default_robot()
    s = checker.spheres
    q = np.random.default_rng(4).uniform(robot.limits.lower, robot.limits.upper, (300, 7))
    c = sphere_centers(robot, s, q)
    world = primitive_sdf(scene, c.reshape(-1, 3))[0].reshape(len(q), -1) - s.radius
    a, b = s.self_pairs.T
    own = np.linalg.norm(c[:, a] - c[:, b], axis=-1) - s.radius[a] - s.radius[b]
    ref = np.minimum(world.min(1), own.min(1))
    np.testing.assert_allclose(checker.config_distance(q), ref, atol=1e-12)
    valid = checker.config_valid(q, margin=0.01)
    np.testing.assert_array_equal(valid, ref > 0.01)
    assert 0 < valid.sum() < len(q)


def test_generic_world_sdf_path_equals_analytic(scene, checker):
    generic = PlanningChecker(SceneSDF(scene))
    assert isinstance(SceneSDF(scene), WorldSDF) and generic.primitives is None
    rng = np.random.default_rng(5)
    robot = default_robot()
    q = rng.uniform(robot.limits.lower, robot.limits.upper, (100, 7))
    np.testing.assert_allclose(generic.config_distance(q), checker.config_distance(q), atol=1e-12)
    Q = rng.uniform(robot.limits.lower, robot.limits.upper, (3, 8, 7))
    for a, b in zip(generic.trajectory_cost(Q), checker.trajectory_cost(Q)):
        np.testing.assert_allclose(a, b, atol=1e-10)


def test_nominal_poses_are_valid_and_limits_count():
    free = PlanningChecker(Scene.from_primitives("empty"))
    assert np.all(free.config_valid(np.array([NEUTRAL_Q, RETRACT_Q])))
    assert np.all(free.config_distance(np.array([NEUTRAL_Q, RETRACT_Q])) > 0)
    q = NEUTRAL_Q.copy()
    q[3] = 0.5  # joint 4 upper limit is -0.07
    assert not free.config_valid(q[None])[0]


def test_motion_and_swept_cost_see_a_wall_between_waypoints():
    """A thin wall at the hand of NEUTRAL_Q; two waypoints either side of it (base yaw ±0.8)."""
    robot = default_robot()
    q0, q1 = NEUTRAL_Q.copy(), NEUTRAL_Q.copy()
    q0[0], q1[0] = -0.8, 0.8
    hand = robot.ee_matrix(NEUTRAL_Q)[:3, 3]
    wall = Scene.from_primitives("wall", [Cuboid(hand, np.array([0.1, 0.005, 0.1]))])
    pc = PlanningChecker(wall)
    assert np.all(pc.config_valid(np.array([q0, q1])))
    assert not pc.motion_valid(q0, q1)
    assert pc.motion_valid(q0, q0 + 0.05)
    Q = np.array([[q0, q1]])
    assert pc.trajectory_cost(Q, activation=0.01, swept=False)[0][0] < 1e-9
    assert pc.trajectory_cost(Q, activation=0.01, swept=True)[0][0] > 0.01
    with pytest.raises(ValueError, match=r"\(7,\)"):
        pc.motion_valid(q0[None], q1)


def test_trajectory_cost_gradient_matches_finite_differences(checker):
    rng = np.random.default_rng(6)
    robot = default_robot()
    Q = rng.uniform(robot.limits.lower, robot.limits.upper, (4, 6, 7))
    for swept in (False, True):
        cost, grad = checker.trajectory_cost(Q, activation=0.03, swept=swept, self_weight=3.0)
        assert cost.shape == (4,) and grad.shape == Q.shape and np.all(cost > 0)
        eps = 1e-6
        for b, t, j in zip(*(rng.integers(0, n, 40) for n in Q.shape)):
            Qp, Qm = Q.copy(), Q.copy()
            Qp[b, t, j] += eps
            Qm[b, t, j] -= eps
            fd = (checker.trajectory_cost(Qp, 0.03, swept, self_weight=3.0)[0][b]
                  - checker.trajectory_cost(Qm, 0.03, swept, self_weight=3.0)[0][b]) / (2 * eps)
            assert abs(fd - grad[b, t, j]) <= 1e-5 * max(1.0, abs(fd)), (swept, b, t, j, fd, grad[b, t, j])


def test_cost_is_zero_when_clear_and_grows_into_obstacles():
    robot = default_robot()
    pc = PlanningChecker(Scene.from_primitives("far", [Cuboid(np.array([3.0, 0, 0]), np.ones(3))]))
    cost, grad = pc.trajectory_cost(np.tile(RETRACT_Q, (2, 4, 1)))
    assert np.all(cost == 0) and np.all(grad == 0)
    hand = robot.ee_matrix(RETRACT_Q)[:3, 3]
    costs = []
    for depth in (0.05, 0.02, 0.0, -0.02):  # gap between the box top and the hand frame
        box = Cuboid(hand - np.array([0, 0, 0.1 + depth]), np.array([0.2, 0.2, 0.2]))
        costs.append(PlanningChecker(Scene.from_primitives("b", [box])).trajectory_cost(RETRACT_Q[None, None])[0][0])
    assert costs[0] < costs[1] < costs[2] < costs[3]


def test_bad_input_messages(checker):
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        checker.config_valid(NEUTRAL_Q)  # a (7,) is not silently a batch
    with pytest.raises(ValueError, match=r"\(B, T, 7\)"):
        checker.trajectory_cost(np.zeros((32, 7)))
    with pytest.raises(ValueError, match="NaN"):
        checker.config_distance(np.full((1, 7), np.nan))
    with pytest.raises(ValueError, match="positive"):
        checker.trajectory_cost(np.zeros((1, 2, 7)), activation=0.0)
    with pytest.raises(TypeError, match="sdf"):
        PlanningChecker(object())

    class Wrong:
        def sdf(self, points):
            return np.zeros(1), np.zeros((1, 3))

    with pytest.raises(ValueError, match="world.sdf must return"):
        PlanningChecker(Wrong()).config_distance(np.zeros((2, 7)))

    class Blind:
        def sdf(self, points):
            return np.full(len(points), np.nan), np.zeros((len(points), 3))

    with pytest.raises(ValueError, match="NaN"):
        PlanningChecker(Blind()).trajectory_cost(np.zeros((1, 2, 7)))


# ---------------------------------------------------------------------- conservativeness
def _against_ground_truth(precise: bool) -> tuple[int, int, int, int]:
    """``(missed, false, free, colliding)`` over 20 000 random configurations in 100 random box/cylinder
    scenes, the FCL mesh checker as truth (world and self)."""
    from datagen.collision.groundtruth import GroundTruthChecker

    robot = default_robot()
    spheres = load_spheres(robot)
    rng = np.random.default_rng(np.random.SeedSequence(2024))
    missed = false = free = colliding = 0
    for _ in range(100):
        scene = _random_scene(rng)
        q = rng.uniform(robot.limits.lower, robot.limits.upper, (200, 7))
        truth = GroundTruthChecker(scene, robot).config_free(q)
        mine = PlanningChecker(scene, robot, spheres, precise=precise).config_valid(q)
        missed += int(np.sum(mine & ~truth))
        false += int(np.sum(~mine & truth))
        free += int(truth.sum())
        colliding += int((~truth).sum())
    return missed, false, free, colliding


def test_spheres_are_conservative_against_the_mesh_ground_truth():
    """Every collision the FCL mesh checker sees is seen by the spheres; the false-positive rate stays bounded."""
    missed, false, free, colliding = _against_ground_truth(precise=False)
    assert colliding > 5000  # the scenes do collide
    assert missed == 0
    assert false / free < 0.25  # measured 16.6 % here (8.5 points of it self-collision), see docs/collision.md


def test_two_tier_validity_is_right_against_the_mesh_ground_truth():
    """With the precise tier the spheres' false positives go (only the 0.2 mm margin is left) and
    nothing colliding is called free."""
    missed, false, free, colliding = _against_ground_truth(precise=True)
    assert colliding > 5000
    assert missed == 0
    assert false / free < 0.01


def test_fixed_base_may_rest_on_its_mount_in_both_paths():
    # MπNet's tabletop plate has its top at z = 0, under the base; link0's spheres reach ~8 cm below it
    plate = Scene.from_primitives("plate", [Cuboid(np.array([0.0, 0.0, -0.01]), np.array([0.4, 0.4, 0.02]))])
    block = Scene.from_primitives("block", [Cuboid(np.array([0.0, 0.0, 0.3]), np.array([0.3, 0.3, 0.05]))])
    for world in (plate, SceneSDF(plate)):
        checker = PlanningChecker(world)
        assert checker.config_valid(NEUTRAL_Q[None])[0]
        assert checker.config_cost(NEUTRAL_Q[None])[0][0] == 0.0
    for world in (block, SceneSDF(block)):  # a moving link in the same place is still a collision
        assert not PlanningChecker(world).config_valid(NEUTRAL_Q[None])[0]
