"""Differentiable batched forward kinematics in torch, and points fixed on the robot's links."""

from __future__ import annotations

import numpy as np
import torch

from datagen.robot.model import Robot


def link_surface_points(robot: Robot, per_link: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``per_link`` points sampled uniformly on each collision mesh (area-weighted).

    Returns ``link (M,)`` frame indices and ``points (M, 3)`` in the link frame, M = per_link x meshes.
    """
    import trimesh

    if per_link < 1:
        raise ValueError(f"points per link must be >= 1, got {per_link}")
    links, pts = [], []
    for i, mesh in sorted(robot.collision_meshes.items()):
        p, _ = trimesh.sample.sample_surface(mesh, per_link, seed=rng)
        links.append(np.full(per_link, i))
        pts.append(p)
    return np.concatenate(links), np.concatenate(pts)


class LinkPointsFK(torch.nn.Module):
    """Base-frame positions of points fixed on links: ``q (..., 7)`` [rad] -> ``(..., M, 3)`` [m].

    Mirrors :meth:`datagen.robot.model.Robot.fk` (``T_link = T_parent @ origin @ Rz(q_j)``), differentiable in q.
    """

    def __init__(self, robot: Robot, link: np.ndarray, points: np.ndarray):
        super().__init__()
        link = np.asarray(link, dtype=np.int64)
        points = np.asarray(points, dtype=np.float64)
        if link.ndim != 1 or points.shape != (len(link), 3):
            raise ValueError(f"expected link (M,) and points (M, 3), got {link.shape}, {points.shape}")
        # Only the frames that carry points, and their ancestors, are computed.
        needed = set()
        for i in np.unique(link):
            while i >= 0 and i not in needed:
                needed.add(int(i))
                i = robot.frames[i].parent
        self.order = sorted(needed)  # topological: Robot.frames lists parents first
        self.parent = [robot.frames[i].parent for i in self.order]
        self.joint = [robot.frames[i].joint for i in self.order]
        self.register_buffer("origins", torch.tensor(np.stack([robot.frames[i].origin for i in self.order]),
                                                     dtype=torch.float32))
        # Points grouped by link (stable), so forward is one einsum per link and a single gather back.
        sort = np.argsort(link, kind="stable")
        self.register_buffer("points", torch.tensor(points[sort], dtype=torch.float32))
        self.register_buffer("unsort", torch.from_numpy(np.argsort(sort)))
        frames_sorted, counts = np.unique(link[sort], return_counts=True)
        self.groups = [(int(f), int(c)) for f, c in zip(frames_sorted, counts, strict=True)]

    def frames(self, q: torch.Tensor) -> dict[int, torch.Tensor]:
        """Link frames ``{frame index: (..., 4, 4)}`` for the frames this module needs."""
        if q.shape[-1] != 7:
            raise ValueError(f"expected joint configurations of shape (..., 7), got {tuple(q.shape)}")
        c, s = torch.cos(q), torch.sin(q)
        out: dict[int, torch.Tensor] = {}
        for k, (i, parent, joint) in enumerate(zip(self.order, self.parent, self.joint, strict=True)):
            origin = self.origins[k].expand(q.shape[:-1] + (4, 4))
            if joint >= 0:
                # origin @ Rz(q) mixes the first two columns of the origin
                cj, sj = c[..., joint, None], s[..., joint, None]
                col0 = origin[..., :, 0] * cj + origin[..., :, 1] * sj
                col1 = -origin[..., :, 0] * sj + origin[..., :, 1] * cj
                origin = torch.stack([col0, col1, origin[..., :, 2], origin[..., :, 3]], dim=-1)
            out[i] = origin if parent < 0 else out[parent] @ origin
        return out

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        frames = self.frames(q)
        parts, start = [], 0
        for f, n in self.groups:
            T = frames[f]
            local = self.points[start:start + n]
            parts.append(torch.einsum("...ij,mj->...mi", T[..., :3, :3], local) + T[..., None, :3, 3])
            start += n
        return torch.cat(parts, dim=-2)[..., self.unsort, :]
