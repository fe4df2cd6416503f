"""The pose error, checked against independent references: scipy's rotations and numpy norms."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datagen.robot.transforms import pose_error


def random_poses(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Poses ``shape + (7,)``: positions in a 2 m cube, uniform random unit quaternions (wxyz)."""
    q = rng.normal(size=shape + (4,))
    return np.concatenate([rng.uniform(-1, 1, shape + (3,)), q / np.linalg.norm(q, axis=-1, keepdims=True)], -1)


def scipy_rotation(pose: np.ndarray) -> Rotation:
    return Rotation.from_quat(pose[..., [4, 5, 6, 3]].reshape(-1, 4))  # scipy takes xyzw


def test_pose_error_matches_scipy_and_numpy():
    rng = np.random.default_rng(0)
    a, b = random_poses(rng, (500,)), random_poses(rng, (500,))
    b[:50] = a[:50]  # identical poses: zero error
    b[50:100, 3:] = -a[50:100, 3:]  # the same rotation with the opposite quaternion sign
    b[100:150, 3:] = (scipy_rotation(a[100:150]) * Rotation.from_rotvec([0, 0, 1e-3])).as_quat()[:, [3, 0, 1, 2]]
    translation, rotation = pose_error(a, b)
    assert translation.shape == rotation.shape == (500,)
    np.testing.assert_allclose(translation, np.sqrt(((a[:, :3] - b[:, :3]) ** 2).sum(1)), rtol=1e-12, atol=0)
    reference = (scipy_rotation(b) * scipy_rotation(a).inv()).magnitude()
    # arccos near 1 resolves angles only to ~1e-8 rad
    np.testing.assert_allclose(rotation, reference, rtol=0, atol=1e-7)
    np.testing.assert_allclose(rotation[:100], 0.0, atol=1e-7)
    np.testing.assert_allclose(rotation[100:150], 1e-3, atol=1e-7)
    assert np.all((rotation >= 0) & (rotation <= np.pi))


def test_pose_error_broadcasts_and_is_symmetric():
    rng = np.random.default_rng(1)
    a, goal = random_poses(rng, (4, 6)), random_poses(rng, ())
    translation, rotation = pose_error(a, goal)
    assert translation.shape == rotation.shape == (4, 6)
    back = pose_error(np.broadcast_to(goal, a.shape), a)
    np.testing.assert_allclose(translation, back[0], rtol=1e-15)
    np.testing.assert_allclose(rotation, back[1], atol=1e-12)


def test_pose_error_rejects_other_shapes():
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        pose_error(np.zeros(7), np.zeros(3))
