"""Problems per scene (base + 3N augmentation), their validity, and the picture / stats outputs.

Validity is judged independently of the sampler: the ground-truth FCL checker, joint limits and
the robot's FK (which matches pybullet to 1e-7).
"""

import numpy as np
import pytest

from datagen.collision.groundtruth import GroundTruthChecker
from datagen.robot.model import default_robot, hand_to_right_gripper
from datagen.robot.transforms import quat_angle, quat_to_matrix
from datagen.scenes import make_scene
from datagen.scenes import problems as P
from datagen.store.picture import draw_problem
from datagen.store.stats import columns, summarize
from datagen.world.scene import KINDS, Scene
from datagen.world.types import ORIGINS

N = 4


@pytest.fixture(scope="module")
def generated():
    out = {}
    for k, kind in enumerate(KINDS):
        scene = make_scene(kind, 11, 3)
        probs, drops = P.make_problems(scene, 3, np.random.default_rng(np.random.SeedSequence([11, k])), n=N)
        out[kind] = (scene, probs, drops)
    return out


def in_region(region, point, tol=1e-9):
    local = (point - region.center) @ quat_to_matrix(region.quat)
    return bool(np.all(np.abs(local) <= region.dims / 2 + tol))


def region_of(scene, hand_pose):
    """Indices of the target regions containing the right_gripper point of a panda_hand pose."""
    point = hand_to_right_gripper(hand_pose)[:3]
    return [i for i, r in enumerate(scene.targets) if in_region(r, point)]


@pytest.mark.parametrize("kind", KINDS)
def test_every_kept_problem_is_valid(generated, kind):
    scene, probs, drops = generated[kind]
    robot = default_robot()
    truth = GroundTruthChecker(scene)
    assert len(probs) + sum(drops.values()) == 3 * N
    assert len(probs) >= N  # a healthy yield, not an empty scene
    assert set(drops) <= set(P.DROP_REASONS)
    for p in probs:
        assert p.origin in ORIGINS and p.scene == 3
        assert np.array_equal(p.goal_ik[0], p.goal_q)
        qs = np.concatenate([p.start_q[None], p.goal_ik])
        assert truth.config_free(qs).all()
        assert robot.limits.within(qs).all()
        reached = robot.ee_pose(p.goal_ik)
        assert np.all(np.linalg.norm(reached[:, :3] - p.goal_pose[:3], axis=1) <= 1e-4)
        assert np.all(quat_angle(reached[:, 3:], p.goal_pose[3:]) <= np.deg2rad(0.05))
        start = robot.ee_pose(p.start_q)
        assert not (np.linalg.norm(start[:3] - p.goal_pose[:3]) < 0.005
                    and quat_angle(start[3:], p.goal_pose[3:]) < np.deg2rad(2.86))
        assert len(p.goal_ik) <= P.GOAL_SOLUTIONS
        assert np.all(np.abs(p.goal_ik[:, None] - p.goal_ik[None]).max(-1)[~np.eye(len(p.goal_ik), dtype=bool)]
                      > 1e-3)  # distinct solutions


@pytest.mark.parametrize("kind", KINDS)
def test_augmentation_follows_the_paper(generated, kind):
    scene, probs, _ = generated[kind]
    robot = default_robot()
    origins = [p.origin for p in probs]
    assert origins == sorted(origins, key=ORIGINS.index)  # base first, then by origin
    assert origins.count("base") == 1
    assert origins.count("near_start") <= N - 1 and origins.count("near_end") <= N
    assert origins.count("free_space") <= N
    base = probs[0]
    start0 = robot.ee_pose(base.start_q)
    assert region_of(scene, base.goal_pose)  # the base goal lies in a target region
    middle = (start0[:3] + base.goal_pose[:3]) / 2
    for p in probs[1:]:
        start = robot.ee_pose(p.start_q)
        if p.origin == "near_start":
            assert np.array_equal(p.goal_pose, base.goal_pose)
            assert np.all(np.abs(start[:3] - start0[:3]) <= P.NEAR_BOX / 2 + 1e-4)
            assert quat_angle(start[3:], start0[3:]) < 1e-3
        elif p.origin == "near_end":
            assert np.array_equal(p.start_q, base.start_q)
            assert np.all(np.abs(p.goal_pose[:3] - base.goal_pose[:3]) <= P.NEAR_BOX / 2 + 1e-12)
            assert quat_angle(p.goal_pose[3:], base.goal_pose[3:]) < 1e-9
        else:
            assert np.all(np.abs(p.goal_pose[:3] - middle) <= P.FREE_CUBE / 2 + 1e-9)
            assert np.all(np.abs(start[:3] - middle) <= P.FREE_CUBE / 2 + 1e-4)


def test_base_problem_regions(generated):
    robot = default_robot()
    for kind in ("cubby", "dresser"):
        scene, probs, _ = generated[kind]
        start_regions = region_of(scene, robot.ee_pose(probs[0].start_q))
        goal_regions = region_of(scene, probs[0].goal_pose)
        assert not set(start_regions) & set(goal_regions)  # task-oriented: another pocket; neutral: none
    scene, probs, _ = generated["merged_cubby"]
    starts = [region_of(scene, robot.ee_pose(p.start_q)) for p in probs[:1]]
    # a task-oriented merged-cubby start shares the goal's pocket (a neutral start is in none)
    assert not starts[0] or starts[0] == region_of(scene, probs[0].goal_pose)


def test_reached_scenes_keep_enough_solvable_regions(generated):
    for kind in KINDS:
        s = generated[kind][0]
        assert len(s.targets) >= P.MIN_REACHABLE[kind]
        full = make_scene(kind, 11, 3, check_reach=False)
        assert len(s.targets) <= len(full.targets)


def test_same_generator_same_problems():
    scene = make_scene("merged_cubby", 2, 0)
    a, da = P.make_problems(scene, 0, np.random.default_rng(5), n=2)
    b, db = P.make_problems(scene, 0, np.random.default_rng(5), n=2)
    assert da == db and len(a) == len(b)
    for x, y in zip(a, b):
        assert np.array_equal(x.start_q, y.start_q) and np.array_equal(x.goal_ik, y.goal_ik)


def test_region_pose_sampling_rules():
    rng = np.random.default_rng(0)
    pocket = make_scene("cubby", 0, 0, check_reach=False).targets[0]
    rg = hand_to_right_gripper(P.sample_region_poses(pocket, rng, 2000))
    assert all(in_region(pocket, x) for x in rg[:, :3])
    z = quat_to_matrix(rg[:, 3:])[:, :, 2]  # approach axis
    ref = quat_to_matrix(pocket.frame_quat)[:, 2]
    assert np.allclose(z[:, 2], 0.0)  # horizontal, into the pocket within +-45 degrees
    assert np.degrees(np.arccos(np.clip(z @ ref, -1, 1))).max() <= 45 + 1e-6
    assert np.degrees(np.arccos(np.clip(z @ ref, -1, 1))).max() > 40
    table = next(r for r in make_scene("tabletop", 0, 0, check_reach=False).targets)
    rg = hand_to_right_gripper(P.sample_region_poses(table, rng, 4000))
    lift = (rg[:, 2] - (table.center[2] - table.dims[2] / 2)) / table.dims[2]
    assert abs(lift.mean() - 1 / 3) < 0.02  # 1 - sqrt(U): density falling linearly with height
    R = quat_to_matrix(rg[:, 3:])  # URDF rpy of R = Rz(yaw) Ry(pitch) Rx(roll), MπNet's tabletop rule (docs/scenes.md)
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2]) % (2 * np.pi)
    pitch, yaw = -np.arcsin(R[:, 2, 0]), np.arctan2(R[:, 1, 0], R[:, 0, 0])
    assert roll.min() >= 3 * np.pi / 4 - 1e-9 and roll.max() <= 5 * np.pi / 4 + 1e-9
    assert np.abs(pitch).max() <= np.pi / 8 + 1e-9 and np.abs(yaw).max() <= np.pi / 2 + 1e-9
    assert np.abs(yaw).max() > 0.9 * np.pi / 2  # the full range is used
    drawer_scene = make_scene("dresser", 0, 0, check_reach=False)
    drawer = drawer_scene.targets[0]
    hand = P.sample_region_poses(drawer, rng, 1000)
    R = quat_to_matrix(hand[:, 3:])
    width_axis = quat_to_matrix(drawer_scene.cuboid_quats[0])[:, 0]
    assert np.allclose(R[:, 2, 2], -1.0)  # hand z straight down
    assert np.degrees(np.arccos(np.abs(R[:, :, 1] @ width_axis))).max() <= 45 + 1e-6  # fingers across the drawer
    with pytest.raises(ValueError, match="unknown approach 'side'"):
        P.sample_region_poses(type(table)(table.center, table.dims, table.quat, "side", table.frame_quat), rng, 1)


@pytest.mark.parametrize("n, message", [(0, "n (problems per origin) must be a positive integer, got 0"),
                                        (-2, "n (problems per origin) must be a positive integer, got -2"),
                                        (2.5, "n (problems per origin) must be a positive integer, got 2.5")])
def test_bad_n(n, message):
    with pytest.raises(ValueError) as err:
        P.make_problems(make_scene("cubby", 0, 0, check_reach=False), 0, np.random.default_rng(0), n=n)
    assert str(err.value) == message


def test_scene_without_targets_is_refused():
    empty = Scene.from_primitives("cubby")
    with pytest.raises(ValueError, match="has no target regions"):
        P.make_problems(empty, 0, np.random.default_rng(0))


def test_stats_table(generated):
    scenes = {i: generated[k][0] for i, k in enumerate(KINDS)}
    probs, drops = [], {}
    for i, k in enumerate(KINDS):
        _, ps, d = generated[k]
        probs += [type(p)(i, p.start_q, p.goal_pose, p.goal_q, p.goal_ik, p.origin) for p in ps]
        drops[i] = d
    table = summarize(scenes, probs, drops)
    assert set(table) == set(KINDS) | {"all"}
    for kind in KINDS:
        row = table[kind]
        assert list(row) == columns()
        assert row["scenes"] == 1 and row["cuboids_min"] == scenes[KINDS.index(kind)].n_cuboids
        assert row["problems"] == len(generated[kind][1])
        assert sum(row[f"origin_{o}"] for o in ORIGINS) == row["problems"]
        assert row["problems"] + sum(row[f"drop_{r}"] for r in P.DROP_REASONS) == 3 * N
    assert table["all"]["problems"] == len(probs)
    with pytest.raises(ValueError, match="refers to scene 9"):
        summarize(scenes, [type(probs[0])(9, *[getattr(probs[0], f) for f in
                                               ("start_q", "goal_pose", "goal_q", "goal_ik", "origin")])])


def test_picture_is_written(generated, tmp_path):
    from PIL import Image

    scene, probs, _ = generated["cubby"]
    path = tmp_path / "p.png"
    assert draw_problem(scene, probs[0], path, extra=np.linspace(probs[0].start_q, probs[0].goal_q, 32)) == str(path)
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.shape[0] > 500 and img.shape[1] > 1000
    orange = np.all(np.abs(img.astype(int) - [255, 127, 14]) < 60, axis=-1)
    assert orange.sum() > 1000  # the goal robot is drawn
    with pytest.raises(ValueError, match=r"extra must be configurations of shape \(T, 7\)"):
        draw_problem(scene, probs[0], path, extra=np.zeros(7))
