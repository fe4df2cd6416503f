"""Normalisation, depth back-projection, torch FK and network shapes of the diffusion seeder."""

import numpy as np
import pytest
import torch

from datagen.robot.model import default_robot
from datagen.robot.transforms import make_transform, rotation_about
from diffusion.config import ModelConfig, TrainConfig
from diffusion.kinematics import LinkPointsFK, link_surface_points
from diffusion.model import SeederNet, model_inputs
from diffusion.normalise import PROBLEM_FEATURES, Normalisation, depth_points

torch.set_num_threads(1)
TINY = ModelConfig(image_size=16, patch=8, vit_dim=32, vit_layers=1, vit_heads=2, problem_dim=16,
                   unet_channels=(16, 32, 64), step_dim=32)


@pytest.fixture(scope="module")
def robot():
    return default_robot()


def test_joint_normalisation_round_trip_and_limits(robot):
    norm = Normalisation.for_robot(robot)
    q = np.random.default_rng(0).uniform(robot.limits.lower, robot.limits.upper, (10, 32, 7))
    x = norm.q(q)
    assert x.shape == (10, 32, 7) and x.dtype == np.float32
    assert np.all(np.abs(x) <= 1.0 + 1e-6)
    np.testing.assert_allclose(norm.q_inv(x), q, atol=1e-5)
    np.testing.assert_allclose(norm.q(np.stack([robot.limits.lower, robot.limits.upper])), [[-1] * 7, [1] * 7],
                               atol=1e-6)
    back = Normalisation.from_dict(norm.to_dict())
    np.testing.assert_array_equal(back.q_inv(x), norm.q_inv(x))
    np.testing.assert_array_equal(back.points(q[0, :, :3]), norm.points(q[0, :, :3]))


def test_problem_features_and_bad_shapes(robot):
    norm = Normalisation.for_robot(robot)
    q = np.tile(robot.limits.lower, (3, 1))
    pose = robot.ee_pose(q)
    f = norm.problem(q, pose)
    assert f.shape == (3, PROBLEM_FEATURES)
    # a quaternion and its negative are the same goal
    flipped = pose.copy()
    flipped[:, 3:] *= -1
    np.testing.assert_allclose(norm.problem(q, flipped), f, atol=1e-6)
    with pytest.raises(ValueError, match=r"start_q of shape \(B, 7\)"):
        norm.problem(q[0], pose[0])
    with pytest.raises(ValueError, match="NaN"):
        norm.q(np.full(7, np.nan))


def test_depth_points_match_pinhole_model():
    # a camera 1 m above the origin looking straight down (x right, y down, z forward = -z of the base)
    T = make_transform(rotation_about("x", np.pi), np.array([0.2, 0.1, 1.0]))
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 31.5], [0, 0, 1]])
    depth = np.full((1, 64, 64), 0.8)
    depth[0, :8, :8] = 0.0  # no return in one corner
    p, valid = depth_points(depth, K[None], T[None], 16)
    assert p.shape == (1, 16, 16, 3) and valid.shape == (1, 16, 16)
    assert not valid[0, 0, 0] and not valid[0, 1, 1] and valid[0, 2, 2] and valid.sum() == 16 * 16 - 4
    # pixel (v, u) = (4*i + 2, 4*j + 2); camera point ((u - c) z / f, (v - c) z / f, z); world = R p + t
    i, j = 5, 11
    u, v = 4 * j + 2, 4 * i + 2
    cam = np.array([(u - 31.5) * 0.8 / 100, (v - 31.5) * 0.8 / 100, 0.8])
    np.testing.assert_allclose(p[0, i, j], T[:3, :3] @ cam + T[:3, 3], atol=1e-12)
    assert np.allclose(p[0][valid[0]][:, 2], 0.2)  # the plane 0.8 m below the camera
    # uint16 depth is millimetres
    p_mm, _ = depth_points((depth * 1000).astype(np.uint16), K[None], T[None], 16)
    np.testing.assert_allclose(p_mm, p, atol=1e-9)
    with pytest.raises(ValueError, match="not a multiple"):
        depth_points(depth, K[None], T[None], 24)


def test_torch_fk_matches_robot_fk(robot):
    rng = np.random.default_rng(1)
    link, pts = link_surface_points(robot, 4, rng)
    assert len(np.unique(link)) == len(robot.collision_links())
    fk = LinkPointsFK(robot, link[::-1].copy(), pts[::-1].copy())  # order must be kept, not assumed
    q = rng.uniform(robot.limits.lower, robot.limits.upper, (3, 5, 7))
    F = robot.fk(q)[..., link[::-1], :, :]
    ref = np.einsum("...mij,mj->...mi", F[..., :3, :3], pts[::-1]) + F[..., :3, 3]
    out = fk(torch.tensor(q, dtype=torch.float32))
    assert out.shape == (3, 5, len(link), 3)
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-5)
    # differentiable: gradient of a point's x against the point Jacobian of the numpy model
    qt = torch.tensor(q[0, 0], dtype=torch.float64, requires_grad=True)
    fk64 = fk.double()
    fk64(qt)[0, 0].backward()
    J = robot.point_jacobian(robot.fk(q[0, 0]), link[::-1][:1], ref[0, 0, :1])
    np.testing.assert_allclose(qt.grad.numpy(), J[0, 0], atol=1e-6)


def test_network_shapes(robot):
    net = SeederNet(TINY)
    norm = Normalisation.for_robot(robot)
    B = 3
    T = np.tile(make_transform(rotation_about("x", np.pi), np.array([0.5, 0, 1.2])), (B, 1, 1))
    K = np.tile(np.array([[20.0, 0, 15.5], [0, 20.0, 15.5], [0, 0, 1]]), (B, 1, 1))
    q = np.tile(robot.limits.lower, (B, 1))
    inputs = model_inputs(norm, TINY, np.full((B, 32, 32), 1.0), K, T, q, robot.ee_pose(q))
    cond = net.encode(**inputs)
    assert cond.shape == (B, TINY.vit_dim + TINY.problem_dim)
    eps = net(torch.randn(B, 32, 7), torch.tensor([0, 50, 99]), cond)
    assert eps.shape == (B, 32, 7)
    with pytest.raises(ValueError, match="divisible by 4"):
        net(torch.randn(B, 30, 7), torch.zeros(B, dtype=torch.long), cond)


def test_config_validation_and_yaml(tmp_path):
    with pytest.raises(ValueError, match="multiple of patch"):
        ModelConfig(image_size=60, patch=8)
    f = tmp_path / "c.yaml"
    f.write_text("steps: 10\nmodel: {vit_dim: 32, vit_heads: 2}\n")
    cfg = TrainConfig.from_yaml(str(f))
    assert cfg.steps == 10 and cfg.model.vit_dim == 32 and cfg.model.unet_channels == ModelConfig().unet_channels
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    f.write_text("stpes: 10\n")
    with pytest.raises(ValueError, match=r"unknown training config keys: \['stpes'\]"):
        TrainConfig.from_yaml(str(f))
    f.write_text("model: paper\n")
    assert TrainConfig.from_yaml(str(f)).model.unet_channels == (256, 512, 1024)
