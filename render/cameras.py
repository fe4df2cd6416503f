"""Camera poses around a scene (DiffusionSeeder's grid, and the extra candidates of the view cover for
goals the grid misses), rays against a scene's primitives, and the pinhole geometry of a view.

Azimuth convention: the robot stands at the origin facing +x and scenes lie in front of it, so
azimuth 0 puts the camera on the robot's side of the scene centre (at −x from it), looking along +x
into the cubby pockets and drawers that open towards the robot; positive azimuth swings it towards
+y (counter-clockwise seen from above). Elevation is measured up from the horizontal plane.

Cameras are OpenCV pinholes: x right, y down, z forward; pixel centres at integer coordinates.
"""

from __future__ import annotations

import numpy as np

from datagen.robot.transforms import quat_to_matrix
from datagen.world.scene import Scene

AZIMUTH = (-np.pi / 4, np.pi / 4)  # grid range [rad]
ELEVATION = (np.pi / 5, 2 * np.pi / 5)
RADIUS = (0.7, 1.1)  # camera distance as a multiple of the scene radius R
AZIMUTH_NOISE = np.pi / 8  # uniform ± around each grid value
ELEVATION_NOISE = np.pi / 15
N_AZIMUTH, N_ELEVATION = 4, 3
# Wide enough that a camera at 0.7 R still frames most of the scene (the paper does not state it).
FOV_DEG = 75.0
# Extra candidates for goals the grid misses (render.scene_views.render_scene; docs/render.md, "View cover").
JITTER_SCALE = 2.0  # second round: the grid again with twice the paper's noise
WIDE_AZIMUTH = (-3 * np.pi / 4, 3 * np.pi / 4)  # third round: all round the scene except straight behind it
WIDE_ELEVATION = (np.pi / 12, 5 * np.pi / 12)
N_WIDE = 24
AIM_ELEVATION = (0.0, 5 * np.pi / 12)  # aimed cameras: from level with the goal up to 75° above it
AIM_DIRECTIONS = 32  # directions tried per aimed-at goal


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


def _away(az: np.ndarray, el: np.ndarray) -> np.ndarray:
    """Unit vectors ``(..., 3)`` from a centre to a camera at azimuth ``az (...)``, elevation ``el (...)`` [rad]."""
    return np.stack([-np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def orbit_poses(center: np.ndarray, r: np.ndarray, az: np.ndarray, el: np.ndarray) -> np.ndarray:
    """``T_base_cam (N, 4, 4)`` of cameras at distance ``r (N,)`` [m], azimuth ``az (N,)`` and elevation
    ``el (N,)`` [rad] (module convention) from ``center (3,)`` or ``(N, 3)``, each looking at its centre."""
    r, az, el = (np.asarray(a, float).reshape(-1) for a in (r, az, el))
    center = np.asarray(center, float)
    return look_at(center + r[:, None] * _away(az, el), center)


def camera_poses(center: np.ndarray, radius: float, rng: np.random.Generator, noise: float = 1.0) -> np.ndarray:
    """``T_base_cam (12, 4, 4)``: the 4 × 3 azimuth × elevation grid with noise, looking at ``center (3,)``.

    Grid values span the ranges end to end (``linspace``); each pose adds uniform noise (``noise`` × the
    paper's ±π/8, ±π/15; elevation at most the paper's 2π/5 + π/15) and draws its distance in
    [0.7, 1.1] × ``radius``. Order: azimuth-major (pose i = azimuth i // 3, elevation i % 3).
    """
    shape = (N_AZIMUTH, N_ELEVATION)
    az = np.linspace(*AZIMUTH, N_AZIMUTH)[:, None] + rng.uniform(-noise * AZIMUTH_NOISE, noise * AZIMUTH_NOISE, shape)
    el = np.linspace(*ELEVATION, N_ELEVATION)[None, :] + rng.uniform(-noise * ELEVATION_NOISE,
                                                                      noise * ELEVATION_NOISE, shape)
    # more noise must not tip a camera over the top (straight down, look_at has no image "up"); the
    # paper's own noise stays below this bound
    el = np.minimum(el, ELEVATION[1] + ELEVATION_NOISE)
    r = radius * rng.uniform(*RADIUS, shape)
    return orbit_poses(center, r, az, el)


def wide_poses(center: np.ndarray, radius: float, rng: np.random.Generator, n: int = N_WIDE) -> np.ndarray:
    """``T_base_cam (n, 4, 4)`` looking at ``center (3,)`` from azimuths and elevations uniform over the wide
    ranges (WIDE_AZIMUTH, WIDE_ELEVATION: scenes facing the robot's side, e.g. a shelf beside it, or
    seen level with their pockets), distances in [0.7, 1.1] × ``radius``."""
    az, el = rng.uniform(*WIDE_AZIMUTH, n), rng.uniform(*WIDE_ELEVATION, n)
    return orbit_poses(center, radius * rng.uniform(*RADIUS, n), az, el)


def aimed_poses(scene: Scene, goals: np.ndarray, radius: float, rng: np.random.Generator,
                tol: float = 0.01) -> np.ndarray:
    """``T_base_cam (M, 4, 4)``: cameras looking straight at goals ``(U, 3)`` along free lines of sight.

    Per goal AIM_DIRECTIONS directions uniform over the sphere band of AIM_ELEVATION; a direction
    qualifies if its ray (from ``tol`` off the goal, as :func:`render.visibility.goal_visible` counts a
    goal touching a surface as seen) meets no primitive at all: it leaves the scene, so the camera
    looks from outside it (a ray that is free for a while only, then hits, could place a camera inside a
    pocket or a closed box). The camera sits at a distance drawn in [0.7, 1.1] × ``radius`` as the
    grid's. M ≤ U · AIM_DIRECTIONS (0 where no line of sight leaves the scene, e.g. a goal in a closed box).
    """
    goals = np.asarray(goals, float).reshape(-1, 3)
    shape = (len(goals), AIM_DIRECTIONS)
    az = rng.uniform(-np.pi, np.pi, shape)
    el = np.arcsin(rng.uniform(*np.sin(AIM_ELEVATION), shape))  # uniform over the band's area
    r = radius * rng.uniform(*RADIUS, shape)
    away = _away(az, el)  # goal -> camera
    start = goals[:, None] + tol * away
    free = np.isinf(first_hit(scene, start.reshape(-1, 3), away.reshape(-1, 3))).reshape(shape)
    at = np.broadcast_to(goals[:, None], away.shape)
    return orbit_poses(at[free], r[free], az[free], el[free])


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


def _slabs(o: np.ndarray, d: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit ``(N, K)`` of rays ``o + t d`` (``o, d (N, K, A)`` in the primitives' frames) through
    the slabs ``|x_a| <= half (K, A)`` of all A axes."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        d = np.where(d == 0, 1e-300, d)  # parallel to a slab: inside it for all t or for none (±huge t)
        t1, t2 = (-half - o) / d, (half - o) / d
    return np.minimum(t1, t2).max(-1), np.maximum(t1, t2).min(-1)


def _first_entry(enter: np.ndarray, leave: np.ndarray) -> np.ndarray:
    """``(N,)`` smallest t ≥ 0 in any of the intervals ``[enter, leave] (N, K)`` (inf if none)."""
    t = np.maximum(enter, 0.0)
    return np.where(leave >= t, t, np.inf).min(-1, initial=np.inf)


def first_hit(scene: Scene, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """``t (N,)``: where the rays ``origins + t · dirs`` (``(N, 3)`` each; t in units of ``|dirs|``) first
    meet a primitive of ``scene`` — exactly (slabs for boxes, quadric and caps for cylinders) — with
    t ≥ 0; 0 for an origin inside a primitive, inf for a ray that meets none."""
    origins, dirs = np.asarray(origins, float).reshape(-1, 3), np.asarray(dirs, float).reshape(-1, 3)
    t = np.full(len(origins), np.inf)
    if scene.n_cuboids:
        R = quat_to_matrix(scene.cuboid_quats)  # (K, 3, 3) local -> base
        o = np.einsum("nkj,kji->nki", origins[:, None] - scene.cuboid_centers, R)
        d = np.einsum("nj,kji->nki", dirs, R)
        t = np.minimum(t, _first_entry(*_slabs(o, d, 0.5 * scene.cuboid_dims)))
    if scene.n_cylinders:
        R = quat_to_matrix(scene.cylinder_quats)
        o = np.einsum("nkj,kji->nki", origins[:, None] - scene.cylinder_centers, R)
        d = np.einsum("nj,kji->nki", dirs, R)
        z_in, z_out = _slabs(o[..., 2:], d[..., 2:], 0.5 * scene.cylinder_heights[:, None])
        # inside the infinite cylinder where a t² + 2 b t + c <= 0
        a = d[..., 0] ** 2 + d[..., 1] ** 2
        b = o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1]
        c = o[..., 0] ** 2 + o[..., 1] ** 2 - scene.cylinder_radii ** 2
        disc = b * b - a * c
        along = a < 1e-12  # parallel to the axis: inside for all t or for none
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.sqrt(np.maximum(disc, 0.0))
            r_in = np.where(along, np.where(c <= 0, -np.inf, np.inf), np.where(disc >= 0, (-b - root) / a, np.inf))
            r_out = np.where(along, np.where(c <= 0, np.inf, -np.inf), np.where(disc >= 0, (-b + root) / a, -np.inf))
        t = np.minimum(t, _first_entry(np.maximum(z_in, r_in), np.minimum(z_out, r_out)))
    return t
