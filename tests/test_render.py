"""Cameras, depth rendering (vs an analytic ray cast), goal visibility, view selection, previews."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from datagen.robot.transforms import quat_to_matrix
from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.types import View
from render.cameras import (
    AZIMUTH,
    ELEVATION,
    backproject,
    camera_poses,
    intrinsics,
    look_at,
    project,
    sample_cameras,
    scene_sphere,
)
from render.depth import DepthRenderer, projection_matrix, view_matrix
from render.preview import depth_picture
from render.visibility import goal_visible, problem_views, select_views


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]


SCENE = Scene.from_primitives(
    "test",
    cuboids=[
        Cuboid(np.array([0.8, 0.0, 0.15]), np.array([0.4, 0.9, 0.3])),  # table-like block
        Cuboid(np.array([0.7, 0.25, 0.45]), np.array([0.12, 0.2, 0.3]), _quat([0.2, 0.3, 1.0], 0.7)),
        Cuboid(np.array([0.95, -0.2, 0.5]), np.array([0.05, 0.3, 0.4]), _quat([0, 0, 1], -0.4)),
    ],
    cylinders=[
        Cylinder(np.array([0.7, -0.2, 0.42]), 0.07, 0.24),  # upright
        Cylinder(np.array([0.6, 0.0, 0.36]), 0.05, 0.3, _quat([1, 0, 0], np.pi / 2)),  # lying along y
    ],
)


ONE_BLOCK = Scene.from_primitives("one", [Cuboid(np.array([0.8, 0.0, 0.15]), np.array([0.4, 0.9, 0.3]))])


# ---------------------------------------------------------------- independent analytic ray cast


def _ray_cast(scene: Scene, K: np.ndarray, T: np.ndarray, n: int) -> np.ndarray:
    """Exact z-depth (n, n) of the primitives (0 = miss): ray/slab for boxes, quadric + caps for cylinders."""
    v, u = np.mgrid[0:n, 0:n]
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((n, n))], -1).reshape(-1, 3)
    d = d_cam @ T[:3, :3].T  # camera z = 1 along each ray, so the ray parameter t is the z-depth
    best = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for c in scene.cuboids():
            R = quat_to_matrix(c.quat)
            o, dl, h = R.T @ (T[:3, 3] - c.center), d @ R, 0.5 * c.dims
            t1, t2 = (-h - o) / dl, (h - o) / dl
            tmin, tmax = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
            hit = (tmax >= tmin) & (tmin > 0)
            best = np.where(hit, np.minimum(best, tmin), best)
        for c in scene.cylinders():
            R = quat_to_matrix(c.quat)
            o, dl = R.T @ (T[:3, 3] - c.center), d @ R
            a = dl[:, 0] ** 2 + dl[:, 1] ** 2
            b = 2 * (o[0] * dl[:, 0] + o[1] * dl[:, 1])
            disc = b * b - 4 * a * (o[0] ** 2 + o[1] ** 2 - c.radius**2)
            t_side = (-b - np.sqrt(disc)) / (2 * a)
            ok = (disc >= 0) & (t_side > 0) & (np.abs(o[2] + t_side * dl[:, 2]) <= c.height / 2)
            best = np.where(ok, np.minimum(best, t_side), best)
            for zc in (-c.height / 2, c.height / 2):
                t_cap = (zc - o[2]) / dl[:, 2]
                rho = (o[0] + t_cap * dl[:, 0]) ** 2 + (o[1] + t_cap * dl[:, 1]) ** 2
                ok = (t_cap > 0) & (rho <= c.radius**2)
                best = np.where(ok, np.minimum(best, t_cap), best)
    return np.where(np.isfinite(best), best, 0.0).reshape(n, n)


@pytest.fixture(scope="module")
def cameras():
    return sample_cameras(SCENE, np.random.default_rng(7))


def _errors(depth, ref):
    both = (depth > 0) & (ref > 0)
    return depth[both] - ref[both], np.mean((depth > 0) != (ref > 0))


def test_egl_depth_matches_exact_ray_cast_to_a_millimetre(renderer, cameras):
    if renderer.backend != "egl":
        pytest.skip("pybullet's EGL plugin does not load here (TinyRenderer is checked below)")
    for K, T in cameras[::4]:
        err, mismatch = _errors(renderer.render(SCENE, K, T), _ray_cast(SCENE, K, T, 256))
        assert len(err) > 5000
        assert np.median(np.abs(err)) < 1e-3
        assert np.percentile(np.abs(err), 95) < 5e-3
        assert mismatch < 0.01  # hit / no-hit disagree only along silhouettes


def test_tiny_renderer_fallback_is_within_a_few_millimetres(cameras):
    with DepthRenderer(256, backend="tiny") as tiny:
        assert tiny.backend == "tiny"
        K, T = cameras[5]
        err, mismatch = _errors(tiny.render(SCENE, K, T), _ray_cast(SCENE, K, T, 256))
    assert np.median(np.abs(err)) < 5e-3
    assert mismatch < 0.02


def test_renderer_reuses_its_client_across_scenes(renderer, cameras):
    K, T = cameras[1]
    first = renderer.render(SCENE, K, T)
    err, mismatch = _errors(renderer.render(ONE_BLOCK, K, T), _ray_cast(ONE_BLOCK, K, T, 256))
    assert mismatch < 0.003 and np.mean(err < -0.02) < 0.002, "the previous scene's bodies were not removed"
    np.testing.assert_array_equal(renderer.render(SCENE, K, T), first)


def test_renderers_in_one_process_see_only_their_own_scene(renderer, cameras):
    K, T = cameras[2]
    first = renderer.render(SCENE, K, T)
    for backend in ("auto", "tiny"):
        with DepthRenderer(128, backend=backend) as other:
            K2 = intrinsics(128, 75.0)
            err, mismatch = _errors(other.render(ONE_BLOCK, K2, T), _ray_cast(ONE_BLOCK, K2, T, 128))
            assert mismatch < 0.01 and np.median(np.abs(err)) < 5e-3  # 128²: silhouettes weigh more
            np.testing.assert_array_equal(renderer.render(SCENE, K, T), first)
            assert other.render(ONE_BLOCK, K2, T).any()


def test_nothing_in_view_reads_zero(renderer):
    K = intrinsics(256, 60)
    T = look_at(np.array([0.0, 0.0, 1.0]), np.array([-1.0, 0.0, 1.2]))  # looking away from the scene
    assert not renderer.render(SCENE, K, T).any()
    assert not renderer.render(Scene.from_primitives("empty"), K, T).any()


def test_projection_from_K_is_pybullets_fov_projection():
    K = intrinsics(256, 60.0)
    ours = projection_matrix(K, 256, 256, 0.02, 5.0).T.reshape(-1)
    np.testing.assert_allclose(ours, p.computeProjectionMatrixFOV(60.0, 1.0, 0.02, 5.0), atol=1e-6)


def test_view_matrix_is_pybullets_look_at():
    eye, target = np.array([0.2, -0.3, 0.9]), np.array([0.8, 0.1, 0.3])
    ours = view_matrix(look_at(eye, target)).T.reshape(-1)
    np.testing.assert_allclose(ours, p.computeViewMatrix(eye, target, [0, 0, 1]), atol=1e-6)


def test_bad_camera_input_is_rejected(renderer):
    with pytest.raises(ValueError, match=r"K \(3, 3\) and T_base_cam \(4, 4\)"):
        renderer.render(SCENE, np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match="finite"):
        renderer.render(SCENE, np.full((3, 3), np.nan), np.eye(4))
    with pytest.raises(ValueError, match="another resolution"):
        renderer.render(SCENE, intrinsics(640), np.eye(4))
    with pytest.raises(ValueError, match="backend"):
        DepthRenderer(backend="vulkan")
    closed = DepthRenderer(32, backend="tiny")
    closed.close()
    with pytest.raises(RuntimeError, match="closed"):
        closed.render(SCENE, intrinsics(32), np.eye(4))


# ---------------------------------------------------------------- cameras


def test_camera_grid_follows_the_paper():
    center, R = scene_sphere(SCENE)
    T = camera_poses(center, R, np.random.default_rng(3))
    assert T.shape == (12, 4, 4)
    Rs = T[:, :3, :3]
    np.testing.assert_allclose(Rs @ Rs.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (12, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Rs), 1.0, atol=1e-12)
    off = T[:, :3, 3] - center
    r = np.linalg.norm(off, axis=1)
    assert np.all((r >= 0.7 * R) & (r <= 1.1 * R))
    np.testing.assert_allclose(Rs[:, :, 2], -off / r[:, None], atol=1e-12)  # optical axis at the centre
    assert np.all(Rs[:, 2, 1] < 0)  # image "down" points down in the world
    az = np.arctan2(-off[:, 1], -off[:, 0]).reshape(4, 3)  # 0 = camera on the robot's side, looking +x
    el = np.arcsin(off[:, 2] / r).reshape(4, 3)
    assert np.all(np.abs(az) <= AZIMUTH[1] + np.pi / 8)
    assert np.all((el >= ELEVATION[0] - np.pi / 15) & (el <= ELEVATION[1] + np.pi / 15))
    assert np.all(np.diff(az.mean(1)) > 0) and np.all(np.diff(el.mean(0)) > 0)  # azimuth-major grid


def test_sample_cameras_is_reproducible_and_centres_the_scene():
    a = sample_cameras(SCENE, np.random.default_rng(11), resolution=128)
    b = sample_cameras(SCENE, np.random.default_rng(11), resolution=128)
    assert len(a) == 12
    for (Ka, Ta), (Kb, Tb) in zip(a, b):
        np.testing.assert_array_equal(Ta, Tb)
        np.testing.assert_array_equal(Ka, Kb)
    K, T = a[0]
    assert K[0, 2] == K[1, 2] == 63.5
    uv, z = project(K, T, scene_sphere(SCENE)[0][None])
    np.testing.assert_allclose(uv[0], [63.5, 63.5], atol=1e-9)
    assert z[0] > 0
    with pytest.raises(ValueError, match="empty scene"):
        sample_cameras(Scene.from_primitives("empty"), np.random.default_rng(0))


def test_backproject_inverts_project(cameras):
    K, T = cameras[0]
    depth = np.random.default_rng(0).uniform(0.5, 2.0, (256, 256)).astype(np.float32)
    depth[:10] = 0.0
    pts = backproject(depth, K, T)
    assert pts.shape == (246 * 256, 3)
    uv, z = project(K, T, pts)
    v, u = np.nonzero(depth > 0)
    np.testing.assert_allclose(uv, np.c_[u, v], atol=1e-6)
    np.testing.assert_allclose(z, depth[v, u], rtol=1e-6)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        project(K, T, np.zeros(3))


# ---------------------------------------------------------------- goal visibility and view selection


def _wall_view(renderer):
    wall = Scene.from_primitives("wall", [Cuboid(np.array([1.0, 0.0, 0.5]), np.array([0.02, 1.0, 1.0]))])
    K = intrinsics(256, 60)
    T = look_at(np.array([0.0, 0.0, 0.5]), np.array([1.0, 0.0, 0.5]))
    return View(renderer.render(wall, K, T), K, T)


def test_goal_visible_in_front_of_a_wall_not_behind_it(renderer):
    view = _wall_view(renderer)
    pts = np.array([
        [0.6, 0.1, 0.5],     # in front of the wall
        [0.995, 0.0, 0.4],   # 5 mm inside the wall's face (x = 0.99): within the 1 cm tolerance
        [1.2, 0.1, 0.5],     # behind the wall
        [0.6, 0.1, 3.0],     # outside the image
        [-0.5, 0.0, 0.5],    # behind the camera
        [1.5, 0.0, 1.3],     # above the wall, nothing behind it: no return counts as visible
    ])
    np.testing.assert_array_equal(goal_visible(view, pts), [True, True, False, False, False, True])
    assert not goal_visible(view, pts[1:2], tol=0.001)[0]
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        goal_visible(view, pts[0])


def test_select_views_prefers_new_coverage():
    visible = np.array([
        [1, 1, 0, 0, 0],  # 0
        [1, 1, 1, 0, 0],  # 1: best start
        [0, 0, 0, 1, 1],  # 2: then this one covers the rest
        [0, 0, 0, 0, 0],  # 3: shows no goal, never kept
        [0, 0, 1, 0, 0],  # 4
    ], bool)
    for seed in range(10):
        kept = select_views(visible, np.random.default_rng(seed), max_views=2)
        np.testing.assert_array_equal(kept, [1, 2])
        kept = select_views(visible, np.random.default_rng(seed), max_views=4)
        assert list(kept[:2]) == [1, 2] and set(kept[2:]) == {0, 4}
    assert len(select_views(np.zeros((12, 3), bool), np.random.default_rng(0))) == 0


def test_select_views_breaks_ties_at_random_from_the_rng():
    visible = np.eye(6, 2, dtype=bool) | np.eye(6, 2, k=-2, dtype=bool) | np.eye(6, 2, k=-4, dtype=bool)
    firsts = {int(select_views(visible, np.random.default_rng(s), max_views=1)[0]) for s in range(40)}
    assert firsts == set(range(6))
    kept = select_views(visible, np.random.default_rng(5), max_views=2)
    assert visible[kept].any(0).all()  # second pick covers the other problem
    np.testing.assert_array_equal(kept, select_views(visible, np.random.default_rng(5), max_views=2))


def test_problem_views_lists_kept_views_showing_each_goal():
    visible = np.array([[1, 0, 0], [1, 1, 0], [0, 1, 0]], bool)
    out = problem_views(visible, np.array([2, 0, 1]), width=4)  # visible is (views, problems)
    np.testing.assert_array_equal(out, [[1, 2, -1, -1], [0, 2, -1, -1], [-1, -1, -1, -1]])
    assert out.dtype == np.int32
    with pytest.raises(ValueError, match=r"\(V, P\)"):
        select_views(np.zeros(4, bool), np.random.default_rng(0))


def test_depth_picture_writes_a_png(renderer, cameras, tmp_path):
    K, T = cameras[4]
    view = View(renderer.render(SCENE, K, T), K, T)
    goals = np.array([[0.8, 0.0, 0.35], [0.95, 0.2, 0.18]])
    path = depth_picture(view, goals, tmp_path / "view.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        depth_picture(view, goals[0], tmp_path / "bad.png")
