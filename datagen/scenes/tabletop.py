"""Tabletop: MπNet's front table (plus an optional side table) with 3–15 objects on it.

Each table is split along its length into a task part (objects and targets) and a clear part, as
in MπNet. MπNet's mount plate under the robot (a box with its top at z = 0) is left out: the
robot's base spheres and mesh reach below z = 0, so every configuration would touch it. Objects
are z-aligned cylinders (30 %) or yawed boxes standing on the task tables, with footprints at
least ``MIN_GAP`` apart. Targets are the volumes 1–12 cm above the task-table tops and above each
object's top, gripper top-down.
"""

from __future__ import annotations

import numpy as np

from datagen.scenes.common import TOP_DOWN_FRAME, region, uniform, yaw_quat
from datagen.world.scene import Cuboid, Cylinder, Scene

TABLE_HEIGHT = (0.0, 0.4)
P_RAISED = 0.65  # probability that the tables are raised to U(TABLE_HEIGHT), else at 0
TABLE_THICKNESS = 0.02  # the table top's underside stays at z = -0.02 whatever its height
FRONT_X_MIN = (0.275, 0.375)
FRONT_X_MAX = (1.275, 1.375)
FRONT_Y_MAX = (1.5, 1.65)
FRONT_Y_MIN = {True: (-1.0, -0.75), False: (-0.75, -0.55)}  # keyed by "has a side table"
TASK_FRACTION = (0.55, 0.65)  # share of each table's length that carries objects and targets
P_SIDE_TABLE = 0.5
SIDE_Y_MAX = (-0.325, -0.275)
SIDE_LENGTH = (0.0, 1.375)  # side table extends this far behind the front table's near edge
N_OBJECTS = (3, 15)  # inclusive
P_CYLINDER = 0.3
CYLINDER_RADIUS = (0.05, 0.15)
OBJECT_SIDE = (0.05, 0.15)
OBJECT_HEIGHT = (0.05, 0.35)
OBJECT_YAW = (0.0, np.pi / 2)
MIN_GAP = 0.05  # m between object footprints
LIFT = (0.01, 0.12)  # target height above the supporting surface
PLACEMENT_TRIES = 10  # candidate positions per requested object, as MπNet


def _table(x0, x1, y0, y1, top) -> Cuboid:
    return Cuboid(np.array([(x0 + x1) / 2, (y0 + y1) / 2, (top - TABLE_THICKNESS) / 2]),
                  np.array([x1 - x0, y1 - y0, top + TABLE_THICKNESS]))


def footprint_gap(a: tuple, b: tuple) -> float:
    """Distance [m] between two footprints, 0 if they touch or overlap.

    A footprint is ``("box", center (2,), half (2,), yaw)`` or ``("disc", center (2,), radius, 0)``.
    """
    if a[0] == "disc" and b[0] == "disc":
        return max(float(np.linalg.norm(a[1] - b[1])) - a[2] - b[2], 0.0)
    if a[0] == "disc":
        a, b = b, a
    if b[0] == "disc":
        return max(_point_box_distance(b[1], a) - b[2], 0.0)
    pa, pb = _box_corners(a), _box_corners(b)
    if _boxes_overlap(pa, pb):
        return 0.0
    return min(min(_point_box_distance(p, b) for p in pa), min(_point_box_distance(p, a) for p in pb))


def _box_axes(box) -> np.ndarray:
    c, s = np.cos(box[3]), np.sin(box[3])
    return np.array([[c, s], [-s, c]])  # rows: the box's x and y axes


def _box_corners(box) -> np.ndarray:
    signs = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], float)
    return box[1] + (signs * box[2]) @ _box_axes(box)


def _point_box_distance(p: np.ndarray, box) -> float:
    local = _box_axes(box) @ (p - box[1])
    return float(np.linalg.norm(np.maximum(np.abs(local) - box[2], 0.0)))


def _boxes_overlap(pa: np.ndarray, pb: np.ndarray) -> bool:
    # Separating-axis test over the four edge normals of two rectangles.
    for poly in (pa, pb):
        for i in range(2):
            e = poly[i + 1] - poly[i]
            n = np.array([-e[1], e[0]])
            ra, rb = pa @ n, pb @ n
            if ra.max() < rb.min() or rb.max() < ra.min():
                return False
    return True


def _tables(rng: np.random.Generator) -> tuple[list[Cuboid], list[Cuboid]]:
    """(task tables, clear tables), all with their top at one height."""
    top = uniform(rng, TABLE_HEIGHT) if rng.uniform() < P_RAISED else 0.0
    side = bool(rng.uniform() < P_SIDE_TABLE)
    x0, x1 = uniform(rng, FRONT_X_MIN), uniform(rng, FRONT_X_MAX)
    y0, y1 = uniform(rng, FRONT_Y_MIN[side]), uniform(rng, FRONT_Y_MAX)
    ysplit = y0 + uniform(rng, TASK_FRACTION) * (y1 - y0)
    task, clear = [_table(x0, x1, y0, ysplit, top)], [_table(x0, x1, ysplit, y1, top)]
    if side:
        sy1 = uniform(rng, SIDE_Y_MAX)
        sx0 = x0 - uniform(rng, SIDE_LENGTH)
        sxsplit = x0 - uniform(rng, TASK_FRACTION) * (x0 - sx0)
        task.append(_table(sxsplit, x0, y0, sy1, top))
        clear.append(_table(sx0, sxsplit, y0, sy1, top))
    return task, clear


def _place_objects(rng: np.random.Generator, tables: list[Cuboid], n: int):
    """Up to ``n`` objects on ``tables``; returns (cuboids, cylinders, footprints)."""
    areas = np.array([t.dims[0] * t.dims[1] for t in tables])
    top = float(tables[0].center[2] + tables[0].dims[2] / 2)
    cuboids, cylinders, prints = [], [], []
    for _ in range(PLACEMENT_TRIES * n):
        if len(prints) == n:
            break
        t = tables[int(rng.choice(len(tables), p=areas / areas.sum()))]
        xy = rng.uniform(t.center[:2] - t.dims[:2] / 2, t.center[:2] + t.dims[:2] / 2)
        height = uniform(rng, OBJECT_HEIGHT)
        if rng.uniform() < P_CYLINDER:
            r = uniform(rng, CYLINDER_RADIUS)
            fp, obj = ("disc", xy, r, 0.0), Cylinder(np.array([*xy, top + height / 2]), r, height)
        else:
            dims = np.array([uniform(rng, OBJECT_SIDE), uniform(rng, OBJECT_SIDE), height])
            yaw = uniform(rng, OBJECT_YAW)
            fp = ("box", xy, dims[:2] / 2, yaw)
            obj = Cuboid(np.array([*xy, top + height / 2]), dims, yaw_quat(yaw))
        if all(footprint_gap(fp, other) >= MIN_GAP for other in prints):
            prints.append(fp)
            (cylinders if isinstance(obj, Cylinder) else cuboids).append(obj)
    return cuboids, cylinders, prints


def generate(rng: np.random.Generator) -> Scene | None:
    """A tabletop scene, or None when the drawn number of objects does not fit (caller redraws)."""
    task, clear = _tables(rng)
    n = int(rng.integers(N_OBJECTS[0], N_OBJECTS[1] + 1))
    objects, cylinders, prints = _place_objects(rng, task, n)
    if len(prints) < n:
        return None
    lift = LIFT[1] - LIFT[0]
    targets = [region(t.center + [0, 0, t.dims[2] / 2 + LIFT[0] + lift / 2], [*t.dims[:2], lift], 0.0,
                      "top_down", TOP_DOWN_FRAME) for t in task]
    for o in objects:
        targets.append(region(o.center + [0, 0, o.dims[2] / 2 + LIFT[0] + lift / 2], [*o.dims[:2], lift],
                              2 * np.arctan2(o.quat[3], o.quat[0]), "top_down", TOP_DOWN_FRAME))
    for c in cylinders:
        # the square inscribed in the disc, so every target lies above the object
        side = np.sqrt(2) * c.radius
        targets.append(region(c.center + [0, 0, c.height / 2 + LIFT[0] + lift / 2], [side, side, lift], 0.0,
                              "top_down", TOP_DOWN_FRAME))
    return Scene.from_primitives("tabletop", task + clear + objects, cylinders, targets)
