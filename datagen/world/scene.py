"""A scene: cuboids and cylinders with poses, plus its kind and the target regions of its problems.

Stored column-wise (arrays per primitive type) because every consumer — the SDF, FCL, the renderer,
the zarr writer — works on arrays. Cylinders are z-aligned in their own frame (as FCL and pybullet).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from datagen.robot.transforms import quat_to_matrix

KINDS = ("cubby", "merged_cubby", "tabletop", "dresser")


@dataclass(frozen=True)
class Cuboid:
    """A box: ``center (3,)``, full side lengths ``dims (3,)``, orientation ``quat (4,)`` wxyz."""

    center: np.ndarray
    dims: np.ndarray
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))


@dataclass(frozen=True)
class Cylinder:
    """A z-aligned cylinder in its frame: ``center (3,)``, ``radius``, full ``height``, ``quat (4,)``."""

    center: np.ndarray
    radius: float
    height: float
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))


@dataclass(frozen=True)
class TargetRegion:
    """Where goals are sampled: an oriented box ``center (3,)``, ``dims (3,)``, ``quat (4,)``.

    ``approach`` names the gripper orientation rule of the family ("pocket", "top_down").
    ``frame_quat (4,)`` is the region's reference orientation (e.g. pointing into a cubby pocket).
    """

    center: np.ndarray
    dims: np.ndarray
    quat: np.ndarray
    approach: str
    frame_quat: np.ndarray


@dataclass(frozen=True)
class Scene:
    """Primitives of one scene. Shapes: K cuboids, C cylinders.

    cuboid_centers (K,3) · cuboid_dims (K,3) · cuboid_quats (K,4) · cylinder_centers (C,3) ·
    cylinder_radii (C,) · cylinder_heights (C,) · cylinder_quats (C,4). ``kind`` is one of KINDS
    or a label for imported scenes. ``targets`` are the regions problems draw goals from.
    """

    kind: str
    cuboid_centers: np.ndarray
    cuboid_dims: np.ndarray
    cuboid_quats: np.ndarray
    cylinder_centers: np.ndarray
    cylinder_radii: np.ndarray
    cylinder_heights: np.ndarray
    cylinder_quats: np.ndarray
    targets: tuple[TargetRegion, ...] = ()

    @staticmethod
    def from_primitives(kind: str, cuboids=(), cylinders=(), targets=()) -> Scene:
        cub = list(cuboids)
        cyl = list(cylinders)
        return Scene(
            kind=kind,
            cuboid_centers=np.array([c.center for c in cub], float).reshape(-1, 3),
            cuboid_dims=np.array([c.dims for c in cub], float).reshape(-1, 3),
            cuboid_quats=np.array([c.quat for c in cub], float).reshape(-1, 4),
            cylinder_centers=np.array([c.center for c in cyl], float).reshape(-1, 3),
            cylinder_radii=np.array([c.radius for c in cyl], float).reshape(-1),
            cylinder_heights=np.array([c.height for c in cyl], float).reshape(-1),
            cylinder_quats=np.array([c.quat for c in cyl], float).reshape(-1, 4),
            targets=tuple(targets),
        )

    @property
    def n_cuboids(self) -> int:
        return len(self.cuboid_centers)

    @property
    def n_cylinders(self) -> int:
        return len(self.cylinder_centers)

    def cuboids(self) -> list[Cuboid]:
        return [Cuboid(c, d, q) for c, d, q in zip(self.cuboid_centers, self.cuboid_dims, self.cuboid_quats)]

    def cylinders(self) -> list[Cylinder]:
        return [Cylinder(c, float(r), float(h), q) for c, r, h, q in
                zip(self.cylinder_centers, self.cylinder_radii, self.cylinder_heights, self.cylinder_quats)]

    def corners(self) -> np.ndarray:
        """All primitive bounding-box corners in the base frame, ``(8 * (K + C), 3)``."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        pts = []
        if self.n_cuboids:
            R = quat_to_matrix(self.cuboid_quats)
            local = 0.5 * self.cuboid_dims[:, None, :] * signs[None]
            pts.append(np.einsum("kij,kmj->kmi", R, local) + self.cuboid_centers[:, None])
        if self.n_cylinders:
            R = quat_to_matrix(self.cylinder_quats)
            half = np.stack([self.cylinder_radii, self.cylinder_radii, 0.5 * self.cylinder_heights], -1)
            local = half[:, None, :] * signs[None]
            pts.append(np.einsum("kij,kmj->kmi", R, local) + self.cylinder_centers[:, None])
        return np.concatenate(pts).reshape(-1, 3) if pts else np.zeros((0, 3))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(lo (3,), hi (3,))`` of all primitives."""
        c = self.corners()
        if len(c) == 0:
            return np.zeros(3), np.zeros(3)
        return c.min(0), c.max(0)

    def meshes(self, sections: int = 48):
        """The primitives as one trimesh, cuboids first (cylinders tessellated into ``sections``
        sides; for pictures and rendering only)."""
        import trimesh

        from datagen.robot.transforms import make_transform

        parts = []
        for c in self.cuboids():
            parts.append(trimesh.creation.box(c.dims, make_transform(quat_to_matrix(c.quat), c.center)))
        for c in self.cylinders():
            parts.append(trimesh.creation.cylinder(c.radius, c.height, sections=sections,
                                                   transform=make_transform(quat_to_matrix(c.quat), c.center)))
        return trimesh.util.concatenate(parts) if parts else trimesh.Trimesh()
