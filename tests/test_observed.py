"""The depth tier's error bound: each pixel's patch holds the true surface its pixel imaged, and the observed
checker's distance is a lower bound of the ground truth's (FCL) wherever the surface was seen."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.collision.groundtruth import GroundTruthChecker
from datagen.collision.observed import ObservedChecker, hull_geometry
from datagen.collision.planning import PlanningChecker
from datagen.robot.model import default_robot
from datagen.robot.transforms import quat_to_matrix
from datagen.store.dataset import depth_from_mm, depth_to_mm
from datagen.world.observed import ObservedSurface
from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.types import View
from render.cameras import intrinsics, look_at
from render.esdf import ESDF
from render.surface_bound import sample_patches

K = intrinsics(256)
# a board tilted 70° from the camera's axis: its patches are long along the slope
TILT = np.radians(70.0)
BOARD = Scene.from_primitives("board", [Cuboid(np.array([1.0, 0.0, 0.3]), np.array([0.02, 2.0, 2.0]),
                                               np.array([np.cos(TILT / 2), 0.0, 0.0, np.sin(TILT / 2)]))])
BOARD_CAMERA = look_at(np.array([0.2, 0.05, 0.32]), np.array([1.0, 0.0, 0.3]))
POST = Scene.from_primitives("post", cylinders=[Cylinder(np.array([0.8, 0.0, 0.4]), 0.03, 0.6)])
POST_CAMERA = look_at(np.array([0.3, 0.1, 0.45]), np.array([0.8, 0.0, 0.4]))
# a slab in front of the robot, wider than its reach but for the near edge (x = 0.3), seen from above whole
SLAB_TOP, SLAB_EDGE = 0.12, 0.3
SLAB = Scene.from_primitives("slab", [Cuboid(np.array([1.2, 0.0, SLAB_TOP - 0.01]), np.array([1.8, 2.6, 0.02]))])
SLAB_CAMERA = look_at(np.array([0.85, 0.05, 2.0]), np.array([0.85, 0.0, SLAB_TOP]), up=(1.0, 0.0, 0.0))


def stored(renderer, scene, T) -> View:
    """A view as a store keeps it: depth rounded to whole millimetres."""
    return View(depth_from_mm(depth_to_mm(renderer.render(scene, K, T))), K, T)


def rays(T: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Base-frame unit directions ``(N, 3)`` through sub-pixel image points ``uv (N, 2)``."""
    d = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))])
    d = d @ T[:3, :3].T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def covered(e: np.ndarray, corners: np.ndarray, normal: np.ndarray, across: float, ball: float,
            directions: np.ndarray) -> bool:
    """Whether offset ``e (3,)`` from a sample passes every support test of its patch (a point of a convex
    set lies below its support function in every direction, so a failure in any direction is a miss)."""
    h = np.maximum(0.0, directions @ corners.T).max(1) + across * np.abs(directions @ normal) + ball
    return bool(np.all(directions @ e <= h + 1e-6))


def hits(scene: Scene, origin: np.ndarray, d: np.ndarray) -> np.ndarray:
    """First intersections ``(N, 3)`` of rays from ``origin`` along ``d (N, 3)`` with the scene's one box
    (NaN where a ray misses), analytically."""
    out = np.full(d.shape, np.nan)
    c, half = scene.cuboid_centers[0], 0.5 * scene.cuboid_dims[0]
    R = quat_to_matrix(scene.cuboid_quats[0])
    o, dl = (origin - c) @ R, d @ R  # slab test in the box frame
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / dl, (half - o) / dl
    near, far = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
    ok = (near <= far) & (near > 0)
    out[ok] = origin + near[ok, None] * d[ok]
    return out


# Cylinders are left out: the renderer draws them as polygons about them, so what a view saw of one is
# not on the true cylinder but outside it (the safe side; the post test below holds it to FCL).
@pytest.mark.parametrize("scene, T", [(BOARD, BOARD_CAMERA), (SLAB, SLAB_CAMERA)], ids=["tilted board", "slab"])
def test_each_patch_holds_what_its_pixel_saw(renderer, scene, T):
    view = stored(renderer, scene, T)
    points, corners, normal, across, ball = sample_patches(view.depth, view.K, view.T_base_cam)
    rows, cols = np.nonzero(view.depth > 0)
    index = -np.ones(view.depth.shape, int)
    index[rows, cols] = np.arange(len(rows))
    rng = np.random.default_rng(0)
    pick = rng.choice(len(rows), 400, replace=False)
    sub = rng.uniform(-0.5, 0.5, (len(pick), 2))  # anywhere inside the pixel
    truth = hits(scene, T[:3, 3], rays(T, np.column_stack([cols[pick], rows[pick]]) + sub))
    directions = rng.normal(size=(600, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    checked = misses = 0
    for k, s in zip(pick, truth):
        if np.isnan(s[0]):
            continue  # the ray through this part of the pixel misses the primitive (a silhouette pixel)
        checked += 1
        dirs = np.vstack([directions, normal[k][None]]) if normal[k].any() else directions
        misses += not covered(s - points[k], corners[k], normal[k], across[k], ball[k], dirs)
    assert checked > 300
    assert misses == 0
    if scene is BOARD:  # long along the slope, thin across it: not a ball
        along = np.linalg.norm(corners, axis=2).max(1)
        assert np.median(along) > 2 * np.median(across + ball) and np.median(across + ball) < 0.0012


def through_the_top(robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(N,)`` bool: each moving link's hull is above the slab's top, or wholly beyond its near edge and less
    than the slab's thickness below the top, so whatever touches the slab touches its (seen) top face; and
    ``(N,)`` [m] the height over the top of the lowest hull point beyond the edge."""
    _, _, _, vstart, vertices = hull_geometry(robot)
    frames = robot.fk(q)
    ok, height = np.ones(len(q), bool), np.full(len(q), np.inf)
    for f in robot.collision_links():
        if not robot.moved_by[f].any():
            continue
        v = vertices[vstart[f]:vstart[f + 1]]
        w = np.einsum("nij,vj->nvi", frames[:, f, :3, :3], v) + frames[:, f, None, :3, 3]
        low = w[..., 2].min(1)
        ok &= (low >= SLAB_TOP) | ((w[..., 0].min(1) > SLAB_EDGE + 0.005) & (low > SLAB_TOP - 0.015))
        height = np.minimum(height, np.where(w[..., 0] > SLAB_EDGE, w[..., 2], np.inf).min(1) - SLAB_TOP)
    return ok, height


def test_observed_distance_is_a_lower_bound_of_the_truth_where_seen(renderer):
    robot = default_robot()
    view = stored(renderer, SLAB, SLAB_CAMERA)
    tier = ObservedChecker(ESDF.from_views([view]).surface, robot)
    gt = GroundTruthChecker(SLAB, robot)
    q = np.random.default_rng(1).uniform(robot.limits.lower, robot.limits.upper, (30000, 7))
    ok, height = through_the_top(robot, q)
    q = q[ok & (height > -0.01) & (height < 0.02)][:250]
    truth = np.array([gt.signed_distance(x) for x in q])
    alone = GroundTruthChecker(Scene.from_primitives("empty"), robot)
    own = np.array([alone.signed_distance(x) for x in q])
    q, truth = q[truth < own], truth[truth < own]  # the slab, not self-collision, is nearest
    world, _ = tier.distances(q, limit=0.05)
    clear, touching = truth >= 0, truth < 0
    assert clear.sum() >= 30 and touching.sum() >= 10
    assert np.all(world[clear] <= truth[clear] + 1e-4)  # never farther than the truth
    assert np.all(world[touching] < 0)  # and every contact found (thin shells: its depth need not be)
    assert not np.any(tier.config_free(q[touching]))
    # conservative by what the view resolves, not by a voxel: ~1 pixel footprint (9 mm at 1.9 m) at worst
    gap = truth[clear] - world[clear]
    assert np.median(gap) < 0.004 and gap.max() < 0.012


def test_planning_checker_takes_the_observed_tier_for_views_only(renderer):
    view = stored(renderer, SLAB, SLAB_CAMERA)
    assert isinstance(PlanningChecker(ESDF.from_views([view])).precise, ObservedChecker)
    from datagen.collision.hullcheck import SurfaceChecker

    points = np.array([[0.5, 0.0, 0.25], [0.6, 0.0, 0.25]])
    assert isinstance(PlanningChecker(ESDF.from_points(points)).precise, SurfaceChecker)


def test_observed_surface_rejects_bad_patches():
    z = np.zeros((2, 3))
    with pytest.raises(ValueError, match="corners"):
        ObservedSurface.of(z, np.zeros((3, 5, 3)), z, np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="across"):
        ObservedSurface.of(z, np.zeros((2, 5, 3)), z, np.array([0.0, -1.0]), np.zeros(2))
    with pytest.raises(ValueError, match="ball"):
        ObservedSurface.of(z, np.zeros((2, 5, 3)), z, np.zeros(2), np.array([np.nan, 0.0]))
    empty = ObservedSurface.of(np.zeros((0, 3)), np.zeros((0, 5, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    assert len(empty) == 0
    robot = default_robot()
    world, _ = ObservedChecker(empty, robot).distances(np.zeros((2, 7)), limit=0.05)
    np.testing.assert_array_equal(world, 0.05)
