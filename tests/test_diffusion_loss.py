"""The FK loss: zero for a perfect noise prediction, a hand-computed value for a known joint error."""

import numpy as np
import pytest
import torch

from datagen.robot.model import default_robot
from diffusion.kinematics import LinkPointsFK, link_surface_points
from diffusion.loss import FKLoss
from diffusion.normalise import Normalisation
from diffusion.schedule import Schedule

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def setup():
    robot = default_robot()
    norm = Normalisation.for_robot(robot)
    link, pts = link_surface_points(robot, 6, np.random.default_rng(0))
    loss = FKLoss(LinkPointsFK(robot, link, pts), norm, joint_weight=0.0).double()
    q = np.random.default_rng(3).uniform(robot.limits.lower + 0.3, robot.limits.upper - 0.3, (2, 32, 7))
    return robot, norm, link, pts, loss, q


def test_zero_for_the_true_noise(setup):
    """The x0 implied by the true noise is the data: zero loss, at any step."""
    _, norm, _, _, loss, q = setup
    s = Schedule(100)
    x0 = torch.tensor(norm.q(q), dtype=torch.float64)
    eps = torch.randn_like(x0)
    t = torch.tensor([3, 97])
    x0_hat = s.x0_from_eps(s.add_noise(x0, t, eps), t, eps)
    value, per = loss(x0, x0_hat, torch.ones(2, dtype=torch.float64))
    assert float(value) < 1e-20 and per.shape == (2,)
    # and a wrong noise is not free
    wrong = s.x0_from_eps(s.add_noise(x0, t, eps), t, eps + 0.1)
    assert float(loss(x0, wrong, torch.ones(2, dtype=torch.float64))[0]) > 1e-6


def test_hand_computed_last_joint_error(setup):
    """Turning joint 7 by theta moves a point at distance r from its axis by the chord 2 r sin(theta / 2);
    points on links before joint 7 do not move."""
    robot, norm, link, pts, loss, q = setup
    theta = 0.3
    q_hat = q.copy()
    q_hat[..., 6] += theta

    def unit(a):  # normalised joints in float64 (Normalisation.q rounds to float32)
        return torch.tensor(2 * (a - norm.lower) / (norm.upper - norm.lower) - 1, dtype=torch.float64)

    x0, x0_hat = unit(q), unit(q_hat)
    F = robot.fk(q)  # (2, 32, F, 4, 4)
    FL = F[:, :, link]
    world = np.einsum("btmij,mj->btmi", FL[..., :3, :3], pts) + FL[..., :3, 3]
    axis_T = F[..., robot.joint_frame[6], :, :]
    rel = world - axis_T[..., None, :3, 3]
    along = np.einsum("btmi,bti->btm", rel, axis_T[..., :3, 2])
    r2 = np.sum(rel**2, -1) - along**2
    moved = robot.moved_by[link, 6]
    chord2 = np.where(moved, 4 * r2 * np.sin(theta / 2) ** 2, 0.0)  # (2, 32, M)
    expected_per = chord2.mean((1, 2))
    graph = torch.tensor([0.0, 1.0], dtype=torch.float64)
    value, per = loss(x0, x0_hat, 1 + 4 * graph)
    np.testing.assert_allclose(per.numpy(), expected_per, rtol=1e-6)  # float32 link geometry
    np.testing.assert_allclose(float(value), (expected_per[0] + 5 * expected_per[1]) / 2, rtol=1e-6)
    # the joint term adds joint_weight x the mean squared normalised error: only joint 7 is off
    dx = 2 * theta / (norm.upper[6] - norm.lower[6])
    with_joints = FKLoss(loss.fk, norm, joint_weight=2.0).double()
    _, per2 = with_joints(x0, x0_hat, torch.ones(2, dtype=torch.float64))
    np.testing.assert_allclose(per2.numpy(), expected_per + 2.0 * dx**2 / 7, rtol=1e-6)


def test_shape_errors(setup):
    *_, loss, _ = setup
    with pytest.raises(ValueError, match=r"\(B, T, 7\)"):
        loss(torch.zeros(2, 32, 7), torch.zeros(2, 32, 6), torch.ones(2))
