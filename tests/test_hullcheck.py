"""The precise planning tier (pybullet hulls) against FCL's signed distances, and path certification."""

import numpy as np
import pytest

from datagen.collision.groundtruth import GroundTruthChecker
from datagen.collision.hullcheck import MARGIN, REACH, TOLERANCE, HullChecker
from datagen.collision.planning import PlanningChecker
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.sdf import Checker


def _board_before_hand(gap: float) -> Scene:
    """A 1 cm board across the hand's path at NEUTRAL_Q, ``gap`` [m] from the robot."""
    def board(x):
        return Scene.from_primitives("board", [Cuboid(np.array([x, 0.0, 0.45]), np.array([0.01, 0.6, 0.6]))])

    x = 0.8
    for _ in range(4):  # the nearest robot point may change as the board moves: iterate
        x -= HullChecker(board(x)).distances(NEUTRAL_Q[None], limit=1.0)[0][0] - gap
    return board(x)


@pytest.fixture(scope="module")
def clutter():
    return Scene.from_primitives("clutter", [
        Cuboid(np.array([0.5, 0.0, 0.2]), np.array([0.3, 0.5, 0.02])),
        Cuboid(np.array([0.45, 0.25, 0.45]), np.array([0.2, 0.02, 0.5]), np.array([0.96, 0.0, 0.0, 0.28])),
    ], [Cylinder(np.array([0.55, -0.2, 0.35]), 0.05, 0.3)])


def test_all_three_models_are_checkers(clutter):
    for model in (HullChecker(clutter), GroundTruthChecker(clutter), PlanningChecker(clutter)):
        assert isinstance(model, Checker)


def test_distances_match_fcl_near_contact(clutter):
    rng = np.random.default_rng(0)
    robot = default_robot()
    gt, hull = GroundTruthChecker(clutter), HullChecker(clutter, margin=0.0)
    q = np.array([0.0, 0.2, 0.0, -2.0, 0.0, 2.2, 0.8]) + rng.uniform(-0.4, 0.4, (300, 7))
    q = q[robot.limits.within(q)]
    truth = np.array([gt.signed_distance(x) for x in q])
    world, own = hull.distances(q)
    mine = np.minimum(world, own)
    near = truth < REACH - 1e-3
    assert near.sum() > 50 and (truth < 0).sum() > 20  # the sample does reach contact and penetration
    np.testing.assert_allclose(mine[near], truth[near], atol=TOLERANCE)
    assert np.all(mine[~near] >= REACH - 2e-3)
    np.testing.assert_array_equal(hull.config_free(q), truth > 0)


def test_margin_and_neighbouring_links(clutter):
    empty = HullChecker(Scene.from_primitives("empty"))
    assert empty.config_free(NEUTRAL_Q[None])[0]  # touching neighbours (link6/link7, hand/fingers) are not pairs
    near = _board_before_hand(0.3 * MARGIN)
    assert HullChecker(near, margin=0.0).config_free(NEUTRAL_Q[None])[0]
    assert not HullChecker(near).config_free(NEUTRAL_Q[None])[0]


def test_base_may_rest_on_its_mount():
    plate = Scene.from_primitives("plate", [Cuboid(np.array([0.0, 0.0, -0.01]), np.array([0.4, 0.4, 0.02]))])
    assert HullChecker(plate).config_free(NEUTRAL_Q[None])[0]


def test_two_tier_frees_what_the_spheres_flag():
    scene = _board_before_hand(0.004)  # 4 mm: inside the spheres' bulge
    assert not PlanningChecker(scene, precise=False).config_valid(NEUTRAL_Q[None])[0]
    assert PlanningChecker(scene).config_valid(NEUTRAL_Q[None])[0]


def _swing_past_a_post(gap: float):
    """A thin post in the hand's way when joint 1 swings; ``(scene, q_before, q_after)``: the swing's
    configurations ``gap`` [m] before and after the post (bisection on the precise distance)."""
    mid = NEUTRAL_Q.copy()
    hand = default_robot().ee_pose(mid)[:3]
    yaw = np.arctan2(hand[1], hand[0])  # the post is thin along the hand's direction of travel
    post = Cuboid(hand, np.array([0.08, 0.01, 0.08]), np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))
    scene = Scene.from_primitives("post", [post])
    hull = HullChecker(scene, margin=0.0)

    def at(theta):
        return mid + theta * np.eye(7)[0]

    ends = []
    for far in (-0.8, 0.8):
        inside, out = 0.0, far
        for _ in range(40):
            m = 0.5 * (inside + out)
            inside, out = (m, out) if hull.distances(at(m)[None], limit=1.0)[0][0] < gap else (inside, m)
        ends.append(at(out))
    return scene, ends[0], ends[1]


def test_path_through_a_post_is_invalid_although_both_ends_are_free():
    scene, a, b = _swing_past_a_post(0.004)  # 4 mm: both ends inside the spheres' bulge
    pc, gt = PlanningChecker(scene), GroundTruthChecker(scene)
    assert not PlanningChecker(scene, precise=False).config_valid(np.stack([a, b])).any()
    assert pc.config_valid(np.stack([a, b])).all() and gt.config_free(np.stack([a, b])).all()
    assert not gt.check_trajectory(np.stack([a, b])).ok
    assert not pc.path_valid(np.stack([a, b]))
    assert not pc.motion_valid(a, b)


def test_path_beside_a_post_is_certified():
    scene, a, _ = _swing_past_a_post(0.004)
    away = a - 0.05 * np.eye(7)[0]  # swinging back, away from the post
    path = np.stack([a, away])
    assert GroundTruthChecker(scene).check_trajectory(path).ok
    assert PlanningChecker(scene).path_valid(path)


def test_path_waypoints_verdict_equals_every_configuration_checked(clutter):
    """path_valid's early-exit pass (coarse configurations first, deepest first, stop at a collision)
    decides a path's waypoints as config_free on every one of them does, in both tiers' modes."""
    rng = np.random.default_rng(3)
    robot = default_robot()
    centre = np.array([0.0, 0.2, 0.0, -2.0, 0.0, 2.2, 0.8])
    verdicts = []
    for precise in (True, False):
        pc = PlanningChecker(clutter, precise=precise)
        for _ in range(40):
            a = centre + rng.uniform(-0.3, 0.3, 7)
            b = a + rng.uniform(-0.3, 0.3, 7)
            path = np.clip(a + np.linspace(0, 1, int(rng.integers(2, 60)))[:, None] * (b - a),
                           robot.limits.lower, robot.limits.upper)
            every = bool(pc.config_free(path).all())
            free, flagged = pc._all_free(path)
            assert free == every
            if free:  # then every flag is known
                np.testing.assert_array_equal(flagged, ~(pc.config_distance(path) > 0.0))
            verdicts.append((precise, every, bool(flagged.any())))
    # the sample has both verdicts, and free paths the spheres flag (the precise tier decided them)
    assert sum(v[1] for v in verdicts) >= 5 and sum(not v[1] for v in verdicts) >= 5
    assert any(p and free and flags for p, free, flags in verdicts)


def test_surface_points_cover_every_hull_within_half_the_spacing():
    import trimesh
    from scipy.spatial import cKDTree

    from datagen.collision.hullcheck import SPACING, surface_points

    robot = default_robot()
    sp = surface_points(robot, SPACING)
    for link in np.unique(sp.frame):
        hull = robot.collision_meshes[int(link)].convex_hull
        probe, _ = trimesh.sample.sample_surface(hull, 3000, seed=0)
        gap, _ = cKDTree(sp.local[sp.frame == link]).query(probe)
        assert gap.max() <= SPACING / 2, robot.names[int(link)]
    # patches hold their points
    for k in range(len(sp.patch_radius)):
        a, b = sp.patch_start[k], sp.patch_start[k + 1]
        assert np.all(sp.frame[a:b] == sp.patch_frame[k])
        assert np.linalg.norm(sp.local[a:b] - sp.patch_center[k], axis=1).max() <= sp.patch_radius[k] + 1e-12


def test_surface_tier_is_within_the_sample_gap_of_the_exact_distance(clutter):
    from datagen.collision.hullcheck import SPACING, SurfaceChecker
    from datagen.world.sdf import SceneSDF

    rng = np.random.default_rng(1)
    robot = default_robot()
    q = np.array([0.0, 0.2, 0.0, -2.0, 0.0, 2.2, 0.8]) + rng.uniform(-0.4, 0.4, (200, 7))
    q = q[robot.limits.within(q)]
    exact, _ = HullChecker(clutter, margin=0.0).distances(q, limit=0.5)
    bound, _ = SurfaceChecker(SceneSDF(clutter)).distances(q, limit=0.5)
    free = exact > 0
    assert free.sum() > 20
    # samples lie on the hulls: never closer than the hulls, and at most half the spacing farther
    assert np.all(bound[free] >= exact[free] - TOLERANCE)
    assert np.all(bound[free] - exact[free] <= SPACING / 2 + TOLERANCE)
    # validity from the samples: nothing penetrating deeper than the sample gap is called free
    ok = SurfaceChecker(SceneSDF(clutter)).config_free(q)
    assert not np.any(ok & (exact < -SPACING / 2))
    assert np.mean(ok[exact > 0.002]) > 0.9


def test_depth_worlds_get_the_surface_tier():
    from datagen.collision.hullcheck import SurfaceChecker
    from datagen.world.sdf import SceneSDF

    scene = _board_before_hand(0.006)  # 6 mm: inside the spheres' bulge
    pc = PlanningChecker(SceneSDF(scene))
    assert isinstance(pc.precise, SurfaceChecker)
    assert not PlanningChecker(SceneSDF(scene), precise=False).config_valid(NEUTRAL_Q[None])[0]
    assert pc.config_valid(NEUTRAL_Q[None])[0]
    assert not PlanningChecker(SceneSDF(_board_before_hand(-0.005))).config_valid(NEUTRAL_Q[None])[0]


def test_checkers_of_the_same_geometry_are_shared_and_answer_as_a_fresh_one(clutter):
    from datagen.collision.hullcheck import SHARED_SCENES, shared_checker

    robot = default_robot()
    again = Scene(**{**clutter.__dict__, "kind": "renamed"})  # same primitives, another scene object
    first = shared_checker(clutter, robot)
    assert shared_checker(again, robot) is first
    assert PlanningChecker(again, robot).precise is first
    moved = Scene.from_primitives("moved", [Cuboid(clutter.cuboid_centers[0] + 0.01, clutter.cuboid_dims[0],
                                                   clutter.cuboid_quats[0])])
    assert shared_checker(moved, robot) is not first
    q = np.random.default_rng(0).uniform(robot.limits.lower, robot.limits.upper, (200, 7))
    for shared, scene in ((first, clutter), (shared_checker(moved, robot), moved)):
        np.testing.assert_array_equal(shared.distances(q)[0], HullChecker(scene, robot).distances(q)[0])
    for k in range(SHARED_SCENES):  # the oldest is let go once as many other scenes were used since
        shared_checker(Scene.from_primitives(f"other {k}", [Cuboid(np.array([0.5, 0.0, 0.1 * k]), np.full(3, 0.1))]),
                       robot)
    assert shared_checker(clutter, robot) is not first
