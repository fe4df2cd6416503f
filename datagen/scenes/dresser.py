"""Dresser: MπNet's procedural chest of drawers standing on the floor, two drawers pulled out.

Built in the dresser's own frame — x across its width, y from back to front (drawers slide out
along +y), z up from the floor — then yawed and placed. The front is split recursively into cells
(MπNet's rule: split with probability p, p decays by ``SPLIT_DECAY`` per level; a side under
``MIN_CELL`` is never split across), each cell holds one drawer of five boards. Targets are the
interiors of the two open drawers, from just above the drawer floor to ``RIM_CLEARANCE`` below
the rim, gripper top-down with its reference yaw along the drawer.
"""

from __future__ import annotations

import numpy as np

from datagen.robot.transforms import rotation_about
from datagen.scenes.common import TOP_DOWN_FRAME, region, uniform, yaw_quat
from datagen.world.scene import Cuboid, Scene

WIDTH = (0.8, 1.2)
DEPTH = (0.2, 0.4)
HEIGHT = (0.55, 0.85)  # interior height of the body
X = (0.55, 0.75)
Y = (-0.1, 0.1)
YAW = (np.pi / 6, 5 * np.pi / 6)  # pi/2 faces the drawers towards the robot
BOARD = 0.01  # body boards and dividing walls
SPLIT_P = 0.7
SPLIT_DECAY = 0.8
MIN_CELL = 0.3
MIN_DRAWERS = 2
N_OPEN = 2
DRAWER_DEPTH = 0.9  # × dresser depth
DRAWER_OPEN = 0.9  # × drawer depth pulled out, so an open drawer sticks out ≤ 0.81 × depth
FRONT_BOARD = 0.019
DRAWER_WALL = 0.004
P_DIFFERENT_LEVEL = 0.7  # MπNet prefers open drawers whose rims are not at one height
SAME_LEVEL_TOL = 0.05
RIM_CLEARANCE = 0.05  # targets are at least this far below the open drawer's rim
TARGET_INSET = 0.02  # and this far inside its walls (MπNet erodes the drawer floor by 2 cm)
FLOOR_CLEARANCE = 0.02  # and above its floor: the fingertips reach 1.6 cm below the target point


def split_front(rng: np.random.Generator, width: float, height: float) -> list[tuple[list, list]]:
    """Cells and walls of a front ``width × height``, by MπNet's recursive split.

    Returns ``(cells, walls)``: cells ``[(u, v, w, h)]`` with (u, v) the cell's lower-left corner on
    the front (u across, v up), walls ``[(u, v, w, h)]`` the dividing boards in the same coordinates.
    """
    cells, walls = [], []

    def split(u, v, w, h, p):
        do = rng.uniform() < p and not (w < MIN_CELL and h < MIN_CELL)
        vertical = rng.uniform() < 0.5 if do else False
        if not do:
            cells.append((u, v, w, h))
            return
        vertical = (vertical or h < MIN_CELL) and w >= MIN_CELL
        if vertical:
            half = w / 2 - BOARD / 2
            walls.append((u + half, v, BOARD, h))
            split(u, v, half, h, p * SPLIT_DECAY)
            split(u + half + BOARD, v, half, h, p * SPLIT_DECAY)
        else:
            half = h / 2 - BOARD / 2
            walls.append((u, v + half, w, BOARD))
            split(u, v, w, half, p * SPLIT_DECAY)
            split(u, v + half + BOARD, w, half, p * SPLIT_DECAY)

    split(0.0, 0.0, width, height, SPLIT_P)
    return cells, walls


def _drawer_boxes(cell, depth: float, out: float):
    """Boards ``[(centre (3,), dims (3,))]`` of the drawer in ``cell``, pulled out by ``out``."""
    u, v, w, h = cell
    dd, t = DRAWER_DEPTH * depth, DRAWER_WALL
    cx, cz, fy = u + w / 2, BOARD + v + h / 2, depth / 2 + out  # fy: inner face of the front board
    return [
        ((cx, fy + FRONT_BOARD / 2, cz), (w, FRONT_BOARD, h)),
        ((cx, fy - (dd - t) / 2, cz + (t - h) / 2), (w - 2 * t, dd - t, t)),
        ((cx + (w - t) / 2, fy - (dd - t) / 2, cz), (t, dd - t, h)),
        ((cx - (w - t) / 2, fy - (dd - t) / 2, cz), (t, dd - t, h)),
        ((cx, fy - dd + t / 2, cz), (w, t, h)),
    ]


def _open_pair(rng: np.random.Generator, cells: list) -> tuple[int, int]:
    i, j = (int(k) for k in rng.choice(len(cells), size=2, replace=False))
    tops = [c[1] + c[3] for c in cells]
    pairs = [(a, b) for a in range(len(cells)) for b in range(len(cells))
             if a != b and abs(tops[a] - tops[b]) > SAME_LEVEL_TOL]
    if abs(tops[i] - tops[j]) <= SAME_LEVEL_TOL and pairs and rng.uniform() < P_DIFFERENT_LEVEL:
        i, j = pairs[int(rng.integers(len(pairs)))]
    return i, j


def generate(rng: np.random.Generator) -> Scene | None:
    """A dresser scene, or None when the front has fewer than ``MIN_DRAWERS`` drawers (caller redraws)."""
    width, depth, height = uniform(rng, WIDTH), uniform(rng, DEPTH), uniform(rng, HEIGHT)
    x, y, yaw = uniform(rng, X), uniform(rng, Y), uniform(rng, YAW)
    cells, walls = split_front(rng, width, height)
    if len(cells) < MIN_DRAWERS:
        return None
    opened = _open_pair(rng, cells)
    t = BOARD
    # body (interior from z = t to t + height, front face at y = depth / 2), in the dresser frame
    # centred on its footprint; front coordinates u run along +x from x = -width / 2
    boxes = [
        ((0, 0, t / 2), (width, depth, t)),
        ((0, 0, height + 1.5 * t), (width, depth, t)),
        ((width / 2 + t / 2, 0, height / 2 + t), (t, depth, height + 2 * t)),
        ((-width / 2 - t / 2, 0, height / 2 + t), (t, depth, height + 2 * t)),
        ((0, -depth / 2 + t / 2, height / 2 + t), (width + 2 * t, t, height + 2 * t)),
    ]
    shift = np.array([-width / 2, 0.0, 0.0])
    boxes += [((u + w / 2 + shift[0], 0, t + v + h / 2), (w, depth, h)) for u, v, w, h in walls]
    targets_local = []
    for k, cell in enumerate(cells):
        out = DRAWER_OPEN * DRAWER_DEPTH * depth if k in opened else 0.0
        moved = (cell[0] + shift[0], *cell[1:])
        boxes += _drawer_boxes(moved, depth, out)
        if k in opened:
            u, v, w, h = moved
            dd = DRAWER_DEPTH * depth
            floor = t + v + DRAWER_WALL + FLOOR_CLEARANCE
            rim = t + v + h
            inner_y0, inner_y1 = depth / 2 + out - dd + DRAWER_WALL, depth / 2 + out
            dims = (w - 2 * DRAWER_WALL - 2 * TARGET_INSET, inner_y1 - inner_y0 - 2 * TARGET_INSET,
                    rim - RIM_CLEARANCE - floor)
            targets_local.append(((u + w / 2, (inner_y0 + inner_y1) / 2, floor + dims[2] / 2), dims))
    R = rotation_about("z", yaw)
    place = np.array([x, y, 0.0])
    q = yaw_quat(yaw)
    cuboids = [Cuboid(R @ np.array(c, float) + place, np.array(d, float), q) for c, d in boxes]
    # The gripper's reference yaw follows the drawer (hand's long axis along the drawer's width);
    # MπNet keeps it world-fixed, which at yaw far from pi/2 turns the hand across narrow drawers:
    # measured 5 % of such IK solutions collision-free.
    frame = rotation_about("z", yaw - np.pi / 2) @ TOP_DOWN_FRAME
    targets = [region(R @ np.array(c, float) + place, d, yaw, "drawer", frame) for c, d in targets_local]
    return Scene.from_primitives("dresser", cuboids, (), targets)
