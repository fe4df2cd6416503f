"""Camera poses around a scene (DiffusionSeeder's grid) and the pinhole geometry of a view.

Azimuth convention: the robot stands at the origin facing +x and scenes lie in front of it, so
azimuth 0 puts the camera on the robot's side of the scene centre (at −x from it), looking along +x
into the cubby pockets and drawers that open towards the robot; positive azimuth swings it towards
+y (counter-clockwise seen from above). Elevation is measured up from the horizontal plane.

Cameras are OpenCV pinholes: x right, y down, z forward; pixel centres at integer coordinates.
"""

from __future__ import annotations

import numpy as np

from datagen.world.scene import Scene

AZIMUTH = (-np.pi / 4, np.pi / 4)  # grid range [rad]
ELEVATION = (np.pi / 5, 2 * np.pi / 5)
RADIUS = (0.7, 1.1)  # camera distance as a multiple of the scene radius R
AZIMUTH_NOISE = np.pi / 8  # uniform ± around each grid value
ELEVATION_NOISE = np.pi / 15
N_AZIMUTH, N_ELEVATION = 4, 3
# Wide enough that a camera at 0.7 R still frames most of the scene (the paper does not state it).
FOV_DEG = 75.0


def intrinsics(resolution: int = 256, fov_deg: float = FOV_DEG) -> np.ndarray:
    """``K (3, 3)`` of a square ``resolution``² image with vertical (= horizontal) field of view ``fov_deg``.

    f = (H/2) / tan(fov/2), c = H/2 − 0.5: the pinhole pybullet's ``computeProjectionMatrixFOV`` renders.
    """
    if resolution < 1 or not 0.0 < fov_deg < 180.0:
        raise ValueError(f"expected resolution >= 1 and 0 < fov_deg < 180, got {resolution}, {fov_deg}")
    f = 0.5 * resolution / np.tan(np.radians(fov_deg) / 2)
    c = 0.5 * resolution - 0.5
    return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_base_cam (..., 4, 4)`` of OpenCV cameras at ``eye (..., 3)`` looking at ``target (..., 3)``.

    Image "up" (−y) is as close to ``up`` as possible; ``eye − target`` must not be parallel to ``up``.
    """
    eye, target = np.broadcast_arrays(np.asarray(eye, float), np.asarray(target, float))
    z = target - eye
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(z, np.broadcast_to(np.asarray(up, float), z.shape))
    nx = np.linalg.norm(x, axis=-1, keepdims=True)
    if np.any(nx < 1e-9):
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    x = x / nx
    y = np.cross(z, x)
    T = np.zeros(eye.shape[:-1] + (4, 4))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2], T[..., :3, 3] = x, y, z, eye
    T[..., 3, 3] = 1.0
    return T


def scene_sphere(scene: Scene) -> tuple[np.ndarray, float]:
    """Centre ``(3,)`` and radius ``R`` of the sphere around the scene's axis-aligned bounds."""
    if scene.n_cuboids + scene.n_cylinders == 0:
        raise ValueError("cannot place cameras around an empty scene (no cuboids or cylinders)")
    lo, hi = scene.bounds()
    return 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))


def camera_poses(center: np.ndarray, radius: float, rng: np.random.Generator) -> np.ndarray:
    """``T_base_cam (12, 4, 4)``: the 4 × 3 azimuth × elevation grid with noise, looking at ``center (3,)``.

    Grid values span the ranges end to end (``linspace``); each pose adds uniform noise and draws its
    distance in [0.7, 1.1] × ``radius``. Order: azimuth-major (pose i = azimuth i // 3, elevation i % 3).
    """
    az = np.linspace(*AZIMUTH, N_AZIMUTH)[:, None] + rng.uniform(-AZIMUTH_NOISE, AZIMUTH_NOISE,
                                                                  (N_AZIMUTH, N_ELEVATION))
    el = np.linspace(*ELEVATION, N_ELEVATION)[None, :] + rng.uniform(-ELEVATION_NOISE, ELEVATION_NOISE,
                                                                      (N_AZIMUTH, N_ELEVATION))
    r = radius * rng.uniform(*RADIUS, (N_AZIMUTH, N_ELEVATION))
    offset = np.stack([-np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    eye = np.asarray(center, float) + r[..., None] * offset
    return look_at(eye.reshape(-1, 3), center)


def sample_cameras(scene: Scene, rng: np.random.Generator, resolution: int = 256,
                   fov_deg: float = FOV_DEG) -> list[tuple[np.ndarray, np.ndarray]]:
    """The paper's 12 cameras around ``scene``: a list of ``(K (3, 3), T_base_cam (4, 4))``."""
    center, radius = scene_sphere(scene)
    K = intrinsics(resolution, fov_deg)
    return [(K.copy(), T) for T in camera_poses(center, radius, rng)]


def project(K: np.ndarray, T_base_cam: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame ``points (N, 3)`` -> pixel coordinates ``uv (N, 2)`` and camera z-depth ``z (N,)``.

    ``uv`` is meaningless where ``z <= 0`` (behind the camera).
    """
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"expected points of shape (N, 3), got {points.shape}")
    R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
    p_cam = (points - t) @ R  # R^T (p - t), row-wise
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p_cam[:, :2] / z[:, None]) * K[[0, 1], [0, 1]] + K[:2, 2]
    return uv, z


def backproject(depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """Base-frame points ``(M, 3)`` of every pixel of ``depth (H, W)`` with a return (depth > 0)."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    p_cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    return p_cam @ T_base_cam[:3, :3].T + T_base_cam[:3, 3]
