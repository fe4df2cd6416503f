"""The fitted sphere model: size, coverage of every link's collision solid, fitting, loading errors."""

import importlib.util
import os

import numpy as np
import pytest
import trimesh

from datagen.robot.model import default_robot
from datagen.robot.spheres import SphereModel, load_spheres, sphere_centers

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _fit_script():
    spec = importlib.util.spec_from_file_location("fit_spheres", os.path.join(ROOT, "scripts", "fit_spheres.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_model_size_and_links():
    robot = default_robot()
    s = load_spheres(robot)
    assert 50 <= len(s.radius) <= 70
    assert set(np.unique(s.link)) == set(robot.collision_links())
    assert np.all((s.radius > 0.005) & (s.radius < 0.15))
    # self pairs only join links the ground truth checks, never spheres of one link
    assert np.all(s.link[s.self_pairs[:, 0]] != s.link[s.self_pairs[:, 1]])


def test_spheres_contain_each_links_collision_solid():
    """Dense random surface and volume samples of every convex hull lie inside a sphere of its link."""
    robot = default_robot()
    s = load_spheres(robot)
    rng = np.random.default_rng(0)
    for idx, mesh in robot.collision_meshes.items():
        hull = mesh.convex_hull
        surface, _ = trimesh.sample.sample_surface(hull, 20000, seed=rng.integers(2**31))
        box = rng.uniform(*hull.bounds, size=(20000, 3))
        pts = np.concatenate([surface, hull.vertices, box[hull.contains(box)]])
        m = s.link == idx
        d = np.linalg.norm(pts[:, None] - s.center[m][None], axis=-1) - s.radius[m]
        assert d.min(1).max() <= 1e-9, robot.names[idx]


def test_sphere_centers_follow_the_links():
    robot = default_robot()
    s = load_spheres(robot)
    q = np.random.default_rng(1).uniform(robot.limits.lower, robot.limits.upper, (5, 7))
    c = sphere_centers(robot, s, q)
    assert c.shape == (5, len(s.radius), 3)
    # distances between spheres on one rigid link do not depend on the configuration
    m = np.flatnonzero(s.link == robot.index["panda_link5"])
    d = np.linalg.norm(c[:, m[:, None]] - c[:, m[None]], axis=-1)
    np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape), atol=1e-12)
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        sphere_centers(robot, s, np.zeros(6))


def test_fit_link_covers_and_is_deterministic():
    fit = _fit_script()
    hull = trimesh.creation.box((0.2, 0.06, 0.04))
    runs = []
    for _ in range(2):
        rng = np.random.default_rng(3)
        elements = fit.covering_elements(hull, rng)
        runs.append(fit.fit_link(elements, 4, rng, fit.hull_planes(hull)))
    (C, R), (C2, R2) = runs
    np.testing.assert_array_equal(C, C2)
    np.testing.assert_array_equal(R, R2)
    pts, _ = trimesh.sample.sample_surface(hull, 5000, seed=0)
    assert (np.linalg.norm(pts[:, None] - C[None], axis=-1) - R).min(1).max() <= 1e-12
    assert R.max() < 0.07  # four spheres along the box, not one around it
    bulge = R + (C @ fit.hull_planes(hull)[:, :3].T - fit.hull_planes(hull)[:, 3]).max(1)
    assert bulge.max() < 0.03


def test_bad_models_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"center \(M, 3\)"):
        SphereModel(np.zeros(2, int), np.zeros((3, 3)), np.ones(2), np.zeros((0, 2), int))
    with pytest.raises(ValueError, match="self_pairs index"):
        SphereModel(np.zeros(2, int), np.zeros((2, 3)), np.ones(2), np.array([[0, 2]]))
    with pytest.raises(ValueError, match="radii positive"):
        SphereModel(np.zeros(2, int), np.zeros((2, 3)), np.array([1.0, 0.0]), np.zeros((0, 2), int))
    with pytest.raises(FileNotFoundError, match="fit_spheres.py"):
        load_spheres(path=str(tmp_path / "none.json"))
