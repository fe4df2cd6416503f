"""Scene families: MπNet's distributions (docs/scenes.md), determinism, degenerate draws, bad input.

Ranges are checked on parameters recovered from the generated primitives (un-yawing the boards),
not on the generator's internals. Geometry only (``check_reach=False``): fast.
"""

import subprocess
import sys

import numpy as np
import pytest

from datagen.robot.transforms import quat_to_matrix
from datagen.scenes import cubby, dresser, make_scene, tabletop
from datagen.scenes.common import BASE_KEEPOUT_RADIUS, base_clearance
from datagen.world.scene import KINDS

N = 300
EPS = 1e-9


def within(value, bounds):
    return bounds[0] - EPS <= value <= bounds[1] + EPS


def yaw_of(quat):
    assert abs(quat[1]) < EPS and abs(quat[2]) < EPS, "primitives are only yawed"
    return 2 * np.arctan2(quat[3], quat[0])


def inside_any(scene, points):
    """(P,) bool: point strictly inside some cuboid or cylinder (independent point-in-solid test)."""
    out = np.zeros(len(points), bool)
    for c, d, q in zip(scene.cuboid_centers, scene.cuboid_dims, scene.cuboid_quats):
        local = (points - c) @ quat_to_matrix(q)
        out |= np.all(np.abs(local) < d / 2 - 1e-6, axis=1)
    for c, r, h in zip(scene.cylinder_centers, scene.cylinder_radii, scene.cylinder_heights):
        rel = points - c
        out |= (np.hypot(rel[:, 0], rel[:, 1]) < r - 1e-6) & (np.abs(rel[:, 2]) < h / 2 - 1e-6)
    return out


def region_points(region, rng, k=64):
    u = rng.uniform(-0.5, 0.5, (k, 3)) * region.dims
    return u @ quat_to_matrix(region.quat).T + region.center


@pytest.fixture(scope="module")
def scenes():
    return {k: [make_scene(k, 7, i, check_reach=False) for i in range(N)] for k in KINDS}


def unyawed_cubby(scene):
    """Recovered board layout of a cubby: yaw, and the 5 outer boards' centres/dims un-rotated."""
    yaw = yaw_of(scene.cuboid_quats[0])
    pivot = scene.cuboid_centers[1].copy()  # the bottom board's centre lies on the yaw axis
    R = quat_to_matrix(scene.cuboid_quats[0])
    local = (scene.cuboid_centers - pivot) @ R + pivot
    return yaw, local, scene.cuboid_dims


@pytest.mark.parametrize("kind", ["cubby", "merged_cubby"])
def test_cubby_ranges(scenes, kind):
    merges = []
    for s in scenes[kind]:
        yaw, c, d = unyawed_cubby(s)
        assert within(yaw, cubby.YAW)
        assert np.allclose(s.cuboid_quats, s.cuboid_quats[0])
        t = d[1, 2]
        assert within(t, cubby.THICKNESS)
        back, bottom, top, right, left = c[:5]
        assert within(bottom[2], cubby.BOTTOM_Z) and within(top[2], cubby.TOP_Z)
        assert within(left[1], cubby.LEFT_Y) and within(right[1], cubby.RIGHT_Y)
        depth = d[1, 0]
        front = bottom[0] - depth / 2
        assert within(front, cubby.FRONT_X) and within(depth, cubby.DEPTH)
        assert np.isclose(back[0], front + depth)
        inner = c[5:]
        walls = [x for x, dims in zip(inner, d[5:]) if dims[1] == t and dims[2] > t]
        shelves = [x for x, dims in zip(inner, d[5:]) if dims[2] == t]
        for w in walls:
            assert within(w[1], cubby.CENTER_Y)
        for sh in shelves:
            assert within(sh[2], cubby.SHELF_Z)
        assert s.corners()[:, 2].min() > -EPS  # no floor, nothing below it
        merges.append((len(shelves), len(walls)))
        assert len(s.targets) == (len(shelves) + 1) * (len(walls) + 1)
        assert all(r.approach == "pocket" for r in s.targets)
    counts = {m: merges.count(m) / len(merges) for m in set(merges)}
    if kind == "cubby":
        assert counts == {(1, 1): 1.0}
    else:
        assert set(counts) == {(1, 0), (0, 1), (0, 0)}  # never the full 2x2 cubby
        assert all(abs(f - 1 / 3) < 0.1 for f in counts.values())


def test_tabletop_ranges(scenes):
    raised, sides, cylinders, objects = 0, 0, 0, 0
    for s in scenes["tabletop"]:
        lo = s.cuboid_centers[:, 2] - s.cuboid_dims[:, 2] / 2
        hi = s.cuboid_centers[:, 2] + s.cuboid_dims[:, 2] / 2
        tables = np.isclose(lo, -tabletop.TABLE_THICKNESS)
        assert tables.sum() in (2, 4)
        top = hi[tables][0]
        assert np.allclose(hi[tables], top) and within(top, tabletop.TABLE_HEIGHT)
        raised += top > 0
        sides += tables.sum() == 4
        x_lo = s.cuboid_centers[tables, 0] - s.cuboid_dims[tables, 0] / 2
        x_hi = s.cuboid_centers[tables, 0] + s.cuboid_dims[tables, 0] / 2
        front = np.isclose(x_hi, x_hi.max())
        assert front.sum() == 2
        assert within(x_lo[front].min(), tabletop.FRONT_X_MIN) and within(x_hi.max(), tabletop.FRONT_X_MAX)
        obj = ~tables
        n = obj.sum() + s.n_cylinders
        assert within(n, tabletop.N_OBJECTS)
        objects += n
        cylinders += s.n_cylinders
        prints = []
        for c, d, q in zip(s.cuboid_centers[obj], s.cuboid_dims[obj], s.cuboid_quats[obj]):
            assert within(d[0], tabletop.OBJECT_SIDE) and within(d[1], tabletop.OBJECT_SIDE)
            assert within(d[2], tabletop.OBJECT_HEIGHT) and within(yaw_of(q) % np.pi, tabletop.OBJECT_YAW)
            assert np.isclose(c[2] - d[2] / 2, top)
            prints.append(("box", c[:2], d[:2] / 2, yaw_of(q)))
        for c, r, h in zip(s.cylinder_centers, s.cylinder_radii, s.cylinder_heights):
            assert within(r, tabletop.CYLINDER_RADIUS) and within(h, tabletop.OBJECT_HEIGHT)
            assert np.isclose(c[2] - h / 2, top)
            prints.append(("disc", c[:2], r, 0.0))
        for i in range(len(prints)):
            for j in range(i):
                assert tabletop.footprint_gap(prints[i], prints[j]) >= tabletop.MIN_GAP - EPS
        rng = np.random.default_rng(0)
        for r in s.targets:
            assert r.approach == "top_down"
            bottom = r.center[2] - r.dims[2] / 2
            assert np.isclose(r.dims[2], tabletop.LIFT[1] - tabletop.LIFT[0])
            support = np.concatenate([hi[tables | obj], s.cylinder_centers[:, 2] + s.cylinder_heights / 2])
            assert np.isclose(support, bottom - tabletop.LIFT[0]).any()
            if bottom - tabletop.LIFT[0] > top + EPS:  # above an object: nothing there
                assert not inside_any(s, region_points(r, rng)).any()
    assert abs(raised / N - tabletop.P_RAISED) < 0.1
    assert abs(sides / N - tabletop.P_SIDE_TABLE) < 0.1
    assert abs(cylinders / objects - tabletop.P_CYLINDER) < 0.05


def test_footprint_gap_hand_computed():
    box = ("box", np.zeros(2), np.array([0.5, 0.5]), 0.0)
    assert tabletop.footprint_gap(box, ("disc", np.array([1.0, 0.0]), 0.25, 0.0)) == pytest.approx(0.25)
    assert tabletop.footprint_gap(("disc", np.zeros(2), 0.1, 0.0), ("disc", np.array([0.0, 0.5]), 0.1, 0.0)) \
        == pytest.approx(0.3)
    diamond = ("box", np.array([2.0, 0.0]), np.array([0.5, 0.5]), np.pi / 4)  # corner at x = 2 - 0.707
    assert tabletop.footprint_gap(box, diamond) == pytest.approx(1.5 - np.sqrt(0.5))
    assert tabletop.footprint_gap(box, ("box", np.array([0.8, 0.8]), np.array([0.5, 0.5]), 0.3)) == 0.0


def test_dresser_ranges(scenes):
    for s in scenes["dresser"]:
        yaw = yaw_of(s.cuboid_quats[0])
        assert within(yaw, dresser.YAW) and np.allclose(s.cuboid_quats, s.cuboid_quats[0])
        R = quat_to_matrix(s.cuboid_quats[0])
        bottom = s.cuboid_centers[0]
        assert within(bottom[0], dresser.X) and within(bottom[1], dresser.Y)
        width, depth, t = s.cuboid_dims[0]
        assert t == dresser.BOARD and within(width, dresser.WIDTH) and within(depth, dresser.DEPTH)
        height = s.cuboid_centers[1, 2] - 1.5 * t
        assert within(height, dresser.HEIGHT)
        assert abs(s.corners()[:, 2].min()) < EPS  # standing on the floor
        n_drawers = (s.n_cuboids - 4) / 6  # 5 body boards, drawers - 1 walls, 5 boards per drawer
        assert n_drawers == int(n_drawers) and n_drawers >= dresser.MIN_DRAWERS
        local = (s.cuboid_centers - np.array([*bottom[:2], 0])) @ R  # dresser frame, front towards +y
        fronts = np.isclose(s.cuboid_dims[:, 1], dresser.FRONT_BOARD)
        assert fronts.sum() == n_drawers
        # a cell under MIN_CELL is never split across, so no drawer is narrower than half of one
        assert s.cuboid_dims[fronts][:, [0, 2]].min() >= (dresser.MIN_CELL - dresser.BOARD) / 2 - EPS
        walls = s.cuboid_dims[5:5 + int(n_drawers) - 1]  # dividing boards follow the body
        assert np.allclose(walls[:, 1], depth) and np.all(np.isclose(walls[:, [0, 2]], t).sum(axis=1) == 1)
        tiled = s.cuboid_dims[fronts][:, [0, 2]].prod(axis=1).sum() + walls[:, [0, 2]].prod(axis=1).sum()
        assert np.isclose(tiled, width * height)  # drawer fronts and walls tile the front exactly
        out = local[fronts, 1] - depth / 2 - dresser.FRONT_BOARD / 2
        opened = out > EPS
        assert opened.sum() == dresser.N_OPEN
        assert np.allclose(out[opened], dresser.DRAWER_OPEN * dresser.DRAWER_DEPTH * depth)
        assert len(s.targets) == dresser.N_OPEN
        rng = np.random.default_rng(0)
        for r in s.targets:
            assert r.approach == "drawer"
            rl = (r.center - np.array([*bottom[:2], 0])) @ R
            k = np.argmin(np.linalg.norm(local[fronts][opened][:, [0, 2]] - rl[[0, 2]], axis=1))
            front_c, front_d = local[fronts][opened][k], s.cuboid_dims[fronts][opened][k]
            rim = front_c[2] + front_d[2] / 2
            assert r.center[2] + r.dims[2] / 2 <= rim - dresser.RIM_CLEARANCE + EPS
            assert abs(rl[0] - front_c[0]) + r.dims[0] / 2 <= front_d[0] / 2  # within the drawer's width
            assert not inside_any(s, region_points(r, rng)).any()


@pytest.mark.parametrize("kind", ["cubby", "merged_cubby"])
def test_pockets_are_free_space_inside_the_cubby(scenes, kind):
    rng = np.random.default_rng(1)
    for s in scenes[kind][:50]:
        lo, hi = s.bounds()
        for r in s.targets:
            pts = region_points(r, rng)
            assert not inside_any(s, pts).any()
            assert np.all(pts > lo - EPS) and np.all(pts < hi + EPS)


def test_every_family_keeps_clear_of_the_robot_base(scenes):
    for kind in KINDS:
        assert min(base_clearance(s) for s in scenes[kind]) >= BASE_KEEPOUT_RADIUS


def test_same_seed_same_scene_and_index_changes_it():
    for kind in KINDS:
        a, b, c = (make_scene(kind, 3, i, check_reach=False) for i in (11, 11, 12))
        for field in ("cuboid_centers", "cuboid_dims", "cuboid_quats", "cylinder_centers", "cylinder_radii"):
            assert np.array_equal(getattr(a, field), getattr(b, field))
        assert all(np.array_equal(x.center, y.center) for x, y in zip(a.targets, b.targets))
        assert a.cuboid_centers.shape != c.cuboid_centers.shape or not np.allclose(a.cuboid_centers, c.cuboid_centers)
        d = make_scene(kind, 4, 11, check_reach=False)
        assert a.cuboid_centers.shape != d.cuboid_centers.shape or not np.allclose(a.cuboid_centers, d.cuboid_centers)


def test_scene_does_not_depend_on_the_process():
    code = ("from datagen.scenes import make_scene; import numpy as np; "
            "s = make_scene('tabletop', 5, 9, check_reach=False); print(repr(np.round(s.cuboid_centers, 12).tolist()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONHASHSEED": "123", "PATH": ""}).stdout
    here = make_scene("tabletop", 5, 9, check_reach=False)
    assert out.strip() == repr(np.round(here.cuboid_centers, 12).tolist())


def test_degenerate_draws_are_redrawn():
    # a front with one drawer is degenerate: seeds that draw it first still give >= 2 drawers
    rng_draws = [dresser.generate(np.random.default_rng(np.random.SeedSequence([0, i, 4, 0]))) for i in range(60)]
    assert any(d is None for d in rng_draws)
    for i, d in enumerate(rng_draws):
        if d is None:
            s = make_scene("dresser", 0, i, check_reach=False)
            assert (s.n_cuboids - 4) / 6 >= dresser.MIN_DRAWERS


@pytest.mark.parametrize("args, message", [
    (("shelf", 0, 0), "unknown scene kind 'shelf': expected one of cubby, merged_cubby, tabletop, dresser"),
    (("cubby", -1, 0), "root_seed must be a non-negative integer, got -1"),
    (("cubby", 0, 1.5), "index must be a non-negative integer, got 1.5"),
])
def test_bad_input_one_line_error(args, message):
    with pytest.raises(ValueError) as err:
        make_scene(*args, check_reach=False)
    assert str(err.value) == message
