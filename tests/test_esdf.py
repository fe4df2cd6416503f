"""ESDF from depth views: the distance transform vs scipy, distances vs the analytic SDF, gradients vs FD."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.sdf import WorldSDF, primitive_sdf
from datagen.world.types import View
from render.cameras import backproject, intrinsics, look_at, sample_cameras
from render.esdf import ESDF, _squared_edt

VOXEL = 0.015

SHELF = Scene.from_primitives(
    "test",
    cuboids=[
        Cuboid(np.array([0.75, 0.0, 0.2]), np.array([0.3, 0.8, 0.02])),  # shelf board
        Cuboid(np.array([0.9, 0.0, 0.45]), np.array([0.02, 0.8, 0.5])),  # back wall
        Cuboid(np.array([0.7, 0.2, 0.3]), np.array([0.1, 0.1, 0.18]), np.array([0.95, 0.0, 0.0, 0.31])),
    ],
    cylinders=[Cylinder(np.array([0.72, -0.18, 0.31]), 0.05, 0.2)],
)
WALL = Scene.from_primitives("wall", [Cuboid(np.array([1.0, 0.0, 0.5]), np.array([0.04, 1.0, 1.0]))])
WALL_CAMERA = (intrinsics(256, 60), look_at(np.array([0.2, 0.0, 0.5]), np.array([1.0, 0.0, 0.5])))


@pytest.fixture(scope="module")
def shelf_views(renderer):
    cams = sample_cameras(SHELF, np.random.default_rng(2))
    return [View(renderer.render(SHELF, K, T), K, T) for K, T in cams]


@pytest.fixture(scope="module")
def wall_view(renderer):
    K, T = WALL_CAMERA
    return View(renderer.render(WALL, K, T), K, T)


def _free_space_points(views, rng, n=3000):
    """Points on camera rays short of the observed surface: space some view saw to be free, ``(n, 3)``."""
    pts = []
    for v in views:
        surface = backproject(v.depth, v.K, v.T_base_cam)
        eye = v.T_base_cam[:3, 3]
        pts.append(eye + rng.uniform(0.5, 0.97, (len(surface), 1)) * (surface - eye))
    pts = np.concatenate(pts)
    return pts[rng.choice(len(pts), n, replace=False)]


@pytest.mark.parametrize("shape", [(20, 17, 9), (1, 30, 5), (6, 1, 1)])
def test_squared_edt_is_scipys_exact_transform(shape):
    rng = np.random.default_rng(sum(shape))
    target = rng.random(shape) < 0.02
    target.flat[-1] = True  # at least one, in a corner
    np.testing.assert_allclose(_squared_edt(target), distance_transform_edt(~target) ** 2, rtol=0, atol=1e-9)


def test_distances_match_the_exact_sdf_in_observed_free_space(shelf_views):
    views = shelf_views[::4]
    esdf = ESDF.from_views(views, voxel=VOXEL, occlusion=False)  # the seen surfaces alone
    pts = _free_space_points(views, np.random.default_rng(0))
    d, _ = esdf.sdf(pts)
    # occluded space counted as occupied only brings surfaces nearer
    d_occluded, _ = ESDF.from_views(views, voxel=VOXEL).sdf(pts)
    assert np.all(d_occluded <= d + 1e-6) and np.any(d_occluded < d - VOXEL)
    ref, _ = primitive_sdf(SHELF, pts)
    near = ref < 0.1  # within the band planning cares about
    assert near.sum() > 1000
    err = (d - ref)[near]
    assert np.median(np.abs(err)) < 0.5 * VOXEL
    assert np.percentile(np.abs(err), 90) < VOXEL
    assert err.min() > -1.5 * VOXEL  # conservative by at most the voxel staircase
    assert np.percentile(err, 95) < VOXEL  # overestimates only where the nearest surface went unseen


def test_gradient_is_the_derivative_of_the_distance(shelf_views):
    esdf = ESDF.from_views(shelf_views[:2], voxel=VOXEL)
    rng = np.random.default_rng(1)
    shape = np.array(esdf.grid.shape)
    # Inside the grid, away from cell boundaries (where trilinear interpolation has kinks) ...
    cell = rng.integers(0, shape - 1, (300, 3)) + rng.uniform(0.05, 0.95, (300, 3))
    inside = esdf.origin + (cell + 0.5) * VOXEL
    # ... and beyond its faces, edges and corners.
    lo, hi = esdf.origin, esdf.origin + shape * VOXEL
    outside = rng.uniform(lo - 0.3, hi + 0.3, (2000, 3))
    outside = outside[np.any((outside < lo) | (outside > hi), axis=1)][:300]
    h = 1e-6
    for pts in (inside, outside):
        d, grad = esdf.sdf(pts)
        fd = np.stack([(esdf.sdf(pts + h * e)[0] - esdf.sdf(pts - h * e)[0]) / (2 * h) for e in np.eye(3)], 1)
        np.testing.assert_allclose(grad, fd, atol=1e-4)
        # the grid changes by at most a voxel per voxel along each axis, so each partial of the trilinear
        # interpolant is at most 1 (occluded blocks meet free space at corners too: up to sqrt(3) in all)
        assert np.all(np.abs(grad) <= 1.0 + 1e-6)


def test_wall_distance_and_gradient(wall_view):
    esdf = ESDF.from_views([wall_view], voxel=VOXEL)
    gap = np.linspace(0.02, 0.09, 8)
    pts = np.stack([0.98 - gap, np.linspace(-0.2, 0.2, 8), np.linspace(0.3, 0.7, 8)], 1)
    d, grad = esdf.sdf(pts)
    np.testing.assert_allclose(d, gap, atol=VOXEL)
    assert np.all(grad @ np.array([-1.0, 0.0, 0.0]) > 0.95)  # pointing away from the wall, to the camera


def test_space_behind_a_wall_is_occupied_unless_occlusion_is_off(renderer, wall_view):
    hidden = Scene.from_primitives("hidden", WALL.cuboids() + [Cuboid(np.array([1.3, 0.0, 0.5]), np.full(3, 0.2))])
    K, T = WALL_CAMERA
    view = View(renderer.render(hidden, K, T), K, T)
    np.testing.assert_array_equal(view.depth, wall_view.depth)  # the box is entirely behind the wall
    d, _ = ESDF.from_views([view], voxel=VOXEL, occlusion=False).sdf(np.array([[1.3, 0.0, 0.5]]))
    assert primitive_sdf(hidden, np.array([[1.3, 0.0, 0.5]]))[0][0] < 0
    assert d[0] > 0.2  # free as nvblox has it: only the wall's front face (x = 0.98) was seen
    behind = np.array([[1.1, 0.0, 0.5]])  # 12 cm behind the front face, inside the workspace
    assert ESDF.from_views([view], voxel=VOXEL).sdf(behind)[0][0] < 0
    assert ESDF.from_views([view], voxel=VOXEL, occlusion=False).sdf(behind)[0][0] > 0.1


def test_views_merge_on_one_lattice(shelf_views):
    a, b = shelf_views[0], shelf_views[11]
    ea, eb, eab = (ESDF.from_views(v, voxel=VOXEL, occlusion=False) for v in ([a], [b], [a, b]))
    # Voxel centres inside all three grids: the union's free-space distance is the smaller one.
    lo = np.maximum.reduce([e.origin for e in (ea, eb, eab)])
    hi = np.minimum.reduce([e.origin + np.array(e.grid.shape) * VOXEL for e in (ea, eb, eab)])
    ijk = np.random.default_rng(3).integers(0, np.floor((hi - lo) / VOXEL).astype(int), (2000, 3))
    centres = lo + (ijk + 0.5) * VOXEL
    da, db, dab = (e.sdf(centres)[0] for e in (ea, eb, eab))
    free = (da > 0) & (db > 0)
    assert free.sum() > 1000
    np.testing.assert_allclose(dab[free], np.minimum(da, db)[free], atol=1e-6)


def test_is_a_world_sdf_and_handles_empty_and_bad_input(wall_view):
    esdf = ESDF.from_views([wall_view])
    assert isinstance(esdf, WorldSDF)
    blank = View(np.zeros((64, 64), np.float32), intrinsics(64), WALL_CAMERA[1])
    d, grad = ESDF.from_views([blank]).sdf(np.zeros((4, 3)))
    assert np.all(np.isinf(d) & (d > 0)) and not grad.any()
    with pytest.raises(ValueError, match="at least one view"):
        ESDF.from_views([])
    nan_depth = View(np.full((8, 8), np.nan, np.float32), intrinsics(8), WALL_CAMERA[1])
    with pytest.raises(ValueError, match="view 0: expected a finite depth image"):
        ESDF.from_views([nan_depth])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        esdf.sdf(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        esdf.sdf(np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="margin >= voxel"):
        ESDF.from_views([wall_view], voxel=0.02, margin=0.01)
    with pytest.raises(ValueError, match="too large"):
        ESDF.from_points(np.array([[-1.1, -1.1, -0.2], [1.1, 1.1, 1.4]]), voxel=0.003)


def test_plugs_into_the_planning_checker(shelf_views):
    from datagen.collision.planning import PlanningChecker
    from datagen.robot.model import default_robot

    robot = default_robot()
    exact = PlanningChecker(SHELF, robot)
    observed = PlanningChecker(ESDF.from_views(shelf_views[::2], voxel=VOXEL), robot)
    # the sphere distances of the ESDF itself (validity asks the views' patches: tests/test_observed.py)
    points = np.concatenate([backproject(v.depth, v.K, v.T_base_cam) for v in shelf_views[::2]])
    voxels = PlanningChecker(ESDF.from_points(points, voxel=VOXEL), robot)
    self_only = PlanningChecker(Scene.from_primitives("empty"), robot)
    q = np.random.default_rng(4).uniform(robot.limits.lower, robot.limits.upper, (6000, 7))
    d_exact, d_obs = exact.config_distance(q), voxels.config_distance(q)
    # Configurations whose clearance is set by the shelf (not self-collision), near it but not deep
    # inside it (observed solids are thin shells, so deeper penetration reads shallower).
    near = (d_exact < self_only.config_distance(q) - 1e-9) & (d_exact > -0.01) & (d_exact < 0.05)
    assert near.sum() > 20
    np.testing.assert_allclose(d_obs[near], d_exact[near], atol=1.5 * VOXEL)
    assert np.mean(observed.config_valid(q) == exact.config_valid(q)) > 0.97
