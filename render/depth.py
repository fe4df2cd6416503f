"""Metric depth images of a scene's primitives with pybullet (DIRECT; EGL where it loads, else TinyRenderer).

A pybullet client is reused across scenes: a scene is loaded as one visual body per primitive and
replaced (``resetSimulation``) only when a different scene comes in. The robot is not drawn.
"""

from __future__ import annotations

import hashlib
import importlib.util
import weakref

import numpy as np

from datagen.runtime.quiet import c_output_silenced, pybullet
from datagen.world.scene import Scene

NEAR, FAR = 0.02, 5.0  # clip planes [m]; returns beyond FAR read as 0 (no return)


def projection_matrix(K: np.ndarray, width: int, height: int, near: float = NEAR, far: float = FAR) -> np.ndarray:
    """OpenGL projection ``(4, 4)`` that renders OpenCV intrinsics ``K (3, 3)`` into a ``width × height`` image.

    Pixel u's centre is NDC x = 2(u + 0.5)/W − 1, image row 0 is the top (NDC y = +1); the camera looks
    along −z with y up. For ``K = intrinsics(H, fov)`` it equals ``computeProjectionMatrixFOV(fov, 1, near, far)``.
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P = np.zeros((4, 4))
    P[0, 0] = 2 * fx / width
    P[0, 2] = 1 - 2 * (cx + 0.5) / width
    P[1, 1] = 2 * fy / height
    P[1, 2] = 2 * (cy + 0.5) / height - 1
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def view_matrix(T_base_cam: np.ndarray) -> np.ndarray:
    """OpenGL view matrix ``(4, 4)`` (base -> GL camera, which has y up and looks along −z) of an OpenCV camera."""
    R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
    T_cam_base = np.eye(4)
    T_cam_base[:3, :3] = R.T
    T_cam_base[:3, 3] = -R.T @ t
    return np.diag([1.0, -1.0, -1.0, 1.0]) @ T_cam_base


def buffer_to_depth(buf: np.ndarray, near: float = NEAR, far: float = FAR) -> np.ndarray:
    """OpenGL depth buffer ``(H, W)`` in [0, 1] -> metric z-depth ``(H, W)`` float32 [m], 0 where nothing was hit."""
    buf = np.asarray(buf, np.float64)
    z = far * near / (far - (far - near) * buf)
    return np.where(buf < 1.0, z, 0.0).astype(np.float32)


def _scene_key(scene: Scene) -> str:
    h = hashlib.blake2b(digest_size=16)
    for a in (scene.cuboid_centers, scene.cuboid_dims, scene.cuboid_quats, scene.cylinder_centers,
              scene.cylinder_radii, scene.cylinder_heights, scene.cylinder_quats):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
        h.update(b"|")
    return h.hexdigest()


def _xyzw(quats: np.ndarray) -> np.ndarray:
    return np.asarray(quats, float)[:, [1, 2, 3, 0]]


class _Client:
    """A pybullet DIRECT client and the scene loaded into it (``loaded``: its key, or None)."""

    def __init__(self, egl: bool):
        p = pybullet()

        self.p = p
        with c_output_silenced():  # pybullet and its EGL plugin print banners and the EGL device choice
            self.id = p.connect(p.DIRECT)
            spec = importlib.util.find_spec("eglRenderer") if egl else None
            self.egl = spec is not None and p.loadPlugin(spec.origin, "_eglRendererPlugin",
                                                         physicsClientId=self.id) >= 0
        self.loaded: str | None = None
        self._finalizer = weakref.finalize(self, _disconnect, p, self.id)

    def load(self, scene: Scene) -> None:
        """Make ``scene`` the client's world (no-op if it already is)."""
        key = _scene_key(scene)
        if key == self.loaded:
            return
        p, c = self.p, self.id
        p.resetSimulation(physicsClientId=c)
        for center, dims, quat in zip(scene.cuboid_centers, scene.cuboid_dims, _xyzw(scene.cuboid_quats)):
            shape = p.createVisualShape(p.GEOM_BOX, halfExtents=(0.5 * np.asarray(dims)).tolist(),
                                        physicsClientId=c)
            p.createMultiBody(baseVisualShapeIndex=shape, basePosition=center.tolist(),
                              baseOrientation=quat.tolist(), physicsClientId=c)
        for center, r, h, quat in zip(scene.cylinder_centers, scene.cylinder_radii, scene.cylinder_heights,
                                      _xyzw(scene.cylinder_quats)):
            # pybullet's own tessellation (0.7 mm median error on a cylinder). A finer mesh would have to
            # come from a file, which pybullet caches by name forever (memory grows with every scene).
            shape = p.createVisualShape(p.GEOM_CYLINDER, radius=float(r), length=float(h), physicsClientId=c)
            p.createMultiBody(baseVisualShapeIndex=shape, basePosition=center.tolist(),
                              baseOrientation=quat.tolist(), physicsClientId=c)
        self.loaded = key

    def close(self) -> None:
        self._finalizer()


def _disconnect(p, client: int) -> None:
    with c_output_silenced():  # the EGL plugin says goodbye
        p.disconnect(physicsClientId=client)


# pybullet's EGL plugin draws one world per process, whichever client asks (a second client's scene
# shows up in the first one's images), so all EGL renderers of a process share one client. It stays
# up until exit: starting it costs ~1 s.
_SHARED_EGL: dict[str, _Client | None] = {}


def _egl_client() -> _Client | None:
    """The process's EGL client, started on first use; None where the plugin does not load (tried once)."""
    if "client" not in _SHARED_EGL:
        client = _Client(egl=True)
        if not client.egl:
            client.close()
            client = None
        _SHARED_EGL["client"] = client
    return _SHARED_EGL["client"]


class DepthRenderer:
    """Renders ``depth (H, W)`` of a :class:`Scene` seen by an OpenCV camera ``(K, T_base_cam)``.

    ``backend`` is ``'egl'`` (headless OpenGL plugin) or ``'tiny'`` (pybullet's CPU TinyRenderer, ~2 mm
    bias on slanted surfaces); ask for one with ``backend=`` or let ``'auto'`` take EGL when it loads.
    EGL renderers of one process share one pybullet client (see ``_SHARED_EGL``); TinyRenderer ones
    each have their own.
    """

    def __init__(self, resolution: int = 256, near: float = NEAR, far: float = FAR, backend: str = "auto"):
        p = pybullet()

        if resolution < 1:
            raise ValueError(f"expected resolution >= 1, got {resolution}")
        if not 0 < near < far:
            raise ValueError(f"expected 0 < near < far, got near={near}, far={far}")
        if backend not in ("auto", "egl", "tiny"):
            raise ValueError(f"backend must be 'auto', 'egl' or 'tiny', got {backend!r}")
        self._p = p
        self.resolution = resolution
        self.near, self.far = near, far
        client = _egl_client() if backend != "tiny" else None
        if client is None:
            if backend == "egl":
                raise RuntimeError("pybullet's EGL renderer plugin did not load; use backend='tiny' or 'auto'")
            client = _Client(egl=False)
        self._client = client
        self._owns_client = not client.egl
        self.backend = "egl" if self._client.egl else "tiny"
        self._renderer = p.ER_BULLET_HARDWARE_OPENGL if self._client.egl else p.ER_TINY_RENDERER
        self._open = True

    def render(self, scene: Scene, K: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
        """``depth (H, W)`` float32 metric z-depth [m] of ``scene`` (0 = no return within ``far``)."""
        if not self._open:
            raise RuntimeError("DepthRenderer.render: the renderer is closed")
        K = np.asarray(K, float)
        T_base_cam = np.asarray(T_base_cam, float)
        if K.shape != (3, 3) or T_base_cam.shape != (4, 4):
            raise ValueError(f"expected K (3, 3) and T_base_cam (4, 4), got {K.shape} and {T_base_cam.shape}")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(T_base_cam))):
            raise ValueError("K and T_base_cam must be finite")
        n = self.resolution
        if not (0 <= K[0, 2] < n and 0 <= K[1, 2] < n):
            raise ValueError(f"K's principal point ({K[0, 2]}, {K[1, 2]}) is outside this renderer's {n}×{n} "
                             f"image: intrinsics made for another resolution?")
        self._client.load(scene)
        view = view_matrix(T_base_cam).T.reshape(-1).tolist()  # pybullet wants column-major
        proj = projection_matrix(K, n, n, self.near, self.far).T.reshape(-1).tolist()
        with c_output_silenced((1,)):  # the EGL plugin prints its GL vendor on the first image (stdout)
            _, _, _, buf, _ = self._p.getCameraImage(
                n, n, view, proj, renderer=self._renderer, shadow=0,
                flags=self._p.ER_NO_SEGMENTATION_MASK, physicsClientId=self._client.id)
        return buffer_to_depth(np.reshape(buf, (n, n)), self.near, self.far)

    def close(self) -> None:
        """Stop rendering; disconnects a TinyRenderer client (the shared EGL one stays up until exit)."""
        self._open = False
        if self._owns_client:
            self._client.close()

    def __enter__(self) -> DepthRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
