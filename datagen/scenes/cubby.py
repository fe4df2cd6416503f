"""Cubby and merged cubby: MπNet's 2×2 shelf of 7 boards in front of the robot.

The shelf is built axis-aligned, then yawed about its own centre. Targets are the pocket interiors
(between the board faces), with the gripper pointing into the pocket. A merged cubby removes the
middle shelf and/or the centre wall so that a start and a target drawn from two different pockets
of the full cubby share one pocket — MπNet's rule: same column → no shelf, same row → no wall,
diagonal → neither (each of the 6 pocket pairs equally likely).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.robot.transforms import rotation_about
from datagen.scenes.common import POCKET_FRAME, region, uniform, yaw_about, yaw_quat
from datagen.world.scene import Cuboid, Scene

LEFT_Y = (0.6, 0.8)
RIGHT_Y = (-0.8, -0.6)
BOTTOM_Z = (0.1, 0.3)
TOP_Z = (0.6, 0.8)
SHELF_Z = (0.35, 0.55)
FRONT_X = (0.45, 0.65)
DEPTH = (0.15, 0.55)  # back = front + U(DEPTH)
CENTER_Y = (-0.1, 0.1)
THICKNESS = (0.01, 0.03)
YAW = (-np.pi / 18, np.pi / 18)


@dataclass(frozen=True)
class CubbyParams:
    """Board positions of an unrotated cubby [m]; ``yaw`` [rad] about the cubby centre."""

    left: float
    right: float
    bottom: float
    top: float
    shelf: float
    front: float
    back: float
    center: float
    thickness: float
    yaw: float

    @property
    def pivot(self) -> np.ndarray:
        return np.array([(self.front + self.back) / 2, (self.left + self.right) / 2, (self.top + self.bottom) / 2])


def sample_params(rng: np.random.Generator) -> CubbyParams:
    front = uniform(rng, FRONT_X)
    return CubbyParams(left=uniform(rng, LEFT_Y), right=uniform(rng, RIGHT_Y), bottom=uniform(rng, BOTTOM_Z),
                       top=uniform(rng, TOP_Z), shelf=uniform(rng, SHELF_Z), front=front,
                       back=front + uniform(rng, DEPTH), center=uniform(rng, CENTER_Y),
                       thickness=uniform(rng, THICKNESS), yaw=uniform(rng, YAW))


def build(p: CubbyParams, shelf: bool = True, wall: bool = True, kind: str = "cubby") -> Scene:
    """The cubby's boards and pocket targets; ``shelf`` / ``wall`` keep the middle shelf / centre wall."""
    t = p.thickness
    depth, width, height = p.back - p.front, p.left - p.right, p.top - p.bottom
    mx, my, mz = p.pivot
    boxes = [  # (centre, dims) before the yaw; the back wall stands on the floor as in MπNet
        ((p.back, my, p.top / 2), (t, width, p.top)),
        ((mx, my, p.bottom), (depth, width, t)),
        ((mx, my, p.top), (depth, width, t)),
        ((mx, p.right, mz), (depth, t, height + t)),
        ((mx, p.left, mz), (depth, t, height + t)),
    ]
    if wall:
        boxes.append(((mx, p.center, mz), (depth, t, height + t)))
    if shelf:
        boxes.append(((mx, my, p.shelf), (depth, width, t)))
    q = yaw_quat(p.yaw)
    cuboids = [Cuboid(yaw_about(np.array(c), p.pivot, p.yaw), np.array(d, float), q) for c, d in boxes]

    # Pocket interiors between board faces: x from the front edge to the back wall's face.
    ys = [(p.right + t / 2, p.center - t / 2), (p.center + t / 2, p.left - t / 2)] if wall \
        else [(p.right + t / 2, p.left - t / 2)]
    zs = [(p.bottom + t / 2, p.shelf - t / 2), (p.shelf + t / 2, p.top - t / 2)] if shelf \
        else [(p.bottom + t / 2, p.top - t / 2)]
    x0, x1 = p.front, p.back - t / 2
    frame = rotation_about("z", p.yaw) @ POCKET_FRAME
    targets = [region(yaw_about(np.array([(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2]), p.pivot, p.yaw),
                      (x1 - x0, y1 - y0, z1 - z0), p.yaw, "pocket", frame)
               for (z0, z1) in zs for (y0, y1) in ys]
    return Scene.from_primitives(kind, cuboids, (), targets)


def generate(rng: np.random.Generator) -> Scene:
    """A full 2×2 cubby (7 cuboids, 4 pockets)."""
    return build(sample_params(rng))


# The 6 pocket pairs of a 2×2 cubby, as (keep shelf, keep wall) after merging them:
# 2 pairs share a row (wall goes), 2 share a column (shelf goes), 2 are diagonal (both go).
_MERGES = ((True, False), (True, False), (False, True), (False, True), (False, False), (False, False))


def generate_merged(rng: np.random.Generator) -> Scene:
    """A cubby with the middle shelf and/or centre wall removed (5 or 6 cuboids, 1 or 2 pockets)."""
    p = sample_params(rng)
    shelf, wall = _MERGES[int(rng.integers(len(_MERGES)))]
    return build(p, shelf=shelf, wall=wall, kind="merged_cubby")
