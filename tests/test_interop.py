"""MπNet HDF5 and robometrics YAML: frames, geometry, counts, round trips, malformed files."""

from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from datagen.interop import FormatError, ImportedSet, kind_of_label
from datagen.interop.mpinets import read_mpinets, resample, write_mpinets
from datagen.interop.robometrics import parse_robometrics, read_robometrics, write_robometrics
from datagen.robot.model import NEUTRAL_Q, default_robot, hand_to_right_gripper, right_gripper_to_hand
from datagen.robot.transforms import quat_angle
from datagen.world.scene import Scene
from datagen.world.types import Problem

FIXTURES = Path(__file__).resolve().parent / "data"  # copies of shared/fixtures: MπNet-generated problems


def _small_set() -> ImportedSet:
    robot = default_robot()
    scene = Scene(kind="tabletop", cuboid_centers=np.array([[0.6, 0.0, 0.1], [0.6, 0.3, 0.3]]),
                  cuboid_dims=np.array([[0.5, 1.0, 0.02], [0.1, 0.1, 0.2]]),
                  cuboid_quats=np.array([[1.0, 0, 0, 0], [0.9238795, 0, 0, 0.3826834]]),
                  cylinder_centers=np.array([[0.5, -0.3, 0.2]]), cylinder_radii=np.array([0.05]),
                  cylinder_heights=np.array([0.2]), cylinder_quats=np.array([[1.0, 0, 0, 0]]))
    q0 = NEUTRAL_Q
    q1 = NEUTRAL_Q + np.array([0.3, 0.2, -0.1, 0.2, 0.1, -0.2, 0.3])
    traj = np.linspace(q0, q1, 32)
    p = Problem(scene=0, start_q=q0, goal_pose=robot.ee_pose(q1), goal_q=q1, goal_ik=q1[None], origin="base")
    return ImportedSet([scene], [p, p], ["tabletop_neutral_start", "tabletop_neutral_start"], np.stack([traj, traj]))


def test_right_gripper_frame_known_pose():
    # right_gripper = hand · (0, 0, 0.1) · Rz(180°): a hand at the origin, axis-aligned, puts the
    # right_gripper 0.1 m up its z with quaternion (0, 0, 0, 1).
    rg = hand_to_right_gripper(np.array([0.0, 0, 0, 1, 0, 0, 0]))
    np.testing.assert_allclose(rg, [0, 0, 0.1, 0, 0, 0, 1], atol=1e-12)
    hand = right_gripper_to_hand(np.array([0.5, 0.0, 0.3, 0.0, 1.0, 0.0, 0.0]))  # gripper pointing down
    # the hand sits 0.1 m above a downward-pointing gripper
    np.testing.assert_allclose(hand[:3], [0.5, 0.0, 0.4], atol=1e-12)


def test_mpinets_fixture_counts_geometry_frames():
    data = read_mpinets(str(FIXTURES / "mpinets_sample.hdf5"))
    assert len(data.problems) == 74 and len(data.scenes) == 8
    assert sorted({s.kind for s in data.scenes}) == ["cubby", "dresser", "merged_cubby", "tabletop"]
    # zero-thickness walls of merged cubbies and padding rows are gone
    for s in data.scenes:
        assert np.all(s.cuboid_dims > 0) and np.all(s.cylinder_radii > 0)
        np.testing.assert_allclose(np.linalg.norm(s.cuboid_quats, axis=1), 1, atol=1e-5)
    cubby = next(s for s in data.scenes if s.kind == "cubby")
    assert cubby.n_cuboids == 7 and cubby.n_cylinders == 0
    # the goal (from the file's right_gripper field, converted) equals FK of the last row in panda_hand
    robot = default_robot()
    with h5py.File(FIXTURES / "mpinets_sample.hdf5") as f:
        last = f["global_solutions"][:, -1].astype(np.float64)
    fk = robot.ee_pose(last)
    goals = np.stack([p.goal_pose for p in data.problems])
    assert np.abs(fk[:, :3] - goals[:, :3]).max() < 1e-6
    assert np.degrees(quat_angle(fk[:, 3:], goals[:, 3:])).max() < 1e-3
    np.testing.assert_array_equal(np.stack([p.start_q for p in data.problems]), data.trajectories[:, 0])


def test_robometrics_fixture_both_frames_agree():
    rg = read_robometrics(str(FIXTURES / "mpinets_sample.yaml"))
    hand = read_robometrics(str(FIXTURES / "mpinets_sample_panda_hand.yaml"))
    assert len(rg.problems) == len(hand.problems) == 74 and len(rg.scenes) == 8
    a = np.stack([p.goal_pose for p in rg.problems])
    b = np.stack([p.goal_pose for p in hand.problems])
    np.testing.assert_allclose(a[:, :3], b[:, :3], atol=1e-9)
    assert np.degrees(quat_angle(a[:, 3:], b[:, 3:])).max() < 1e-6
    # goal_ik reaches the goal pose in our panda_hand frame
    fk = default_robot().ee_pose(np.stack([p.goal_q for p in rg.problems]))
    assert np.abs(fk[:, :3] - a[:, :3]).max() < 1e-6
    assert set(rg.labels) >= {"cubby_task_oriented", "tabletop_neutral_goal"}
    assert {rg.scenes[p.scene].kind for p in rg.problems} == {"cubby", "merged_cubby", "tabletop", "dresser"}


def test_fixture_formats_describe_the_same_scenes():
    h5 = read_mpinets(str(FIXTURES / "mpinets_sample.hdf5"))
    ym = read_robometrics(str(FIXTURES / "mpinets_sample.yaml"))
    vol = lambda sets: sorted(round(float(np.prod(s.cuboid_dims, 1).sum()), 5) for s in sets.scenes)  # noqa: E731
    assert vol(h5) == pytest.approx(vol(ym), abs=1e-5)


def test_mpinets_round_trip(tmp_path):
    data = _small_set()
    path = tmp_path / "out.hdf5"
    write_mpinets(str(path), data)
    with h5py.File(path) as f:
        assert f["global_solutions"].shape == (2, 50, 7)
        assert f["cuboid_dims"].shape == (2, 2, 3)
    back = read_mpinets(str(path))
    assert len(back.scenes) == 1 and len(back.problems) == 2  # identical obstacles -> one scene
    s0, s1 = data.scenes[0], back.scenes[0]
    for f in ("cuboid_centers", "cuboid_dims", "cuboid_quats", "cylinder_centers", "cylinder_radii",
              "cylinder_heights", "cylinder_quats"):
        np.testing.assert_allclose(getattr(s1, f), getattr(s0, f), atol=1e-6)
    for p, q in zip(data.problems, back.problems):
        np.testing.assert_allclose(q.start_q, p.start_q, atol=1e-6)
        np.testing.assert_allclose(q.goal_pose[:3], p.goal_pose[:3], atol=1e-6)
        assert quat_angle(q.goal_pose[3:], p.goal_pose[3:]) < 1e-6
    np.testing.assert_allclose(back.trajectories[0], resample(data.trajectories[0], 50), atol=1e-6)
    assert back.labels == data.labels


def test_robometrics_round_trip(tmp_path):
    data = _small_set()
    for frame in ("right_gripper", "panda_hand"):
        path = tmp_path / f"{frame}.yaml"
        write_robometrics(str(path), data, frame=frame)
        back = read_robometrics(str(path))
        assert len(back.problems) == 2 and len(back.scenes) == 1 and back.labels == data.labels
        for p, q in zip(data.problems, back.problems):
            np.testing.assert_allclose(q.goal_pose[:3], p.goal_pose[:3], atol=1e-9)
            assert quat_angle(q.goal_pose[3:], p.goal_pose[3:]) < 1e-6
            np.testing.assert_allclose(q.goal_ik, p.goal_ik, atol=1e-12)
        np.testing.assert_allclose(back.scenes[0].cylinder_radii, [0.05])


def test_resample_keeps_ends_and_is_linear_in_time():
    q = np.linspace(np.zeros(7), np.ones(7), 32)
    r = resample(q, 50)
    np.testing.assert_allclose(r[0], q[0])
    np.testing.assert_allclose(r[-1], q[-1])
    np.testing.assert_allclose(np.diff(r, axis=0), 1 / 49, atol=1e-12)


def test_kind_of_label():
    assert kind_of_label("merged_cubby_neutral_start") == "merged_cubby"
    assert kind_of_label("cubby_task_oriented") == "cubby"
    assert kind_of_label("bookshelf_small_panda") == "external"


def test_malformed_hdf5_names_the_problem(tmp_path):
    path = tmp_path / "bad.hdf5"
    with h5py.File(path, "w") as f:
        f.create_dataset("global_solutions", data=np.zeros((3, 50, 7), np.float32))
    with pytest.raises(FormatError, match="missing dataset 'cuboid_centers'"):
        read_mpinets(str(path))
    with h5py.File(path, "w") as f:
        f.create_dataset("global_solutions", data=np.zeros((3, 50, 6), np.float32))
    with pytest.raises(FormatError, match=r"must have shape \(N, T, 7\)"):
        read_mpinets(str(path))
    with pytest.raises(FormatError, match="hybrid_solutions"):
        read_mpinets(str(path), solutions="hybrid_solutions")
    (tmp_path / "junk.hdf5").write_text("not hdf5")
    with pytest.raises(FormatError, match="not a readable HDF5"):
        read_mpinets(str(tmp_path / "junk.hdf5"))


def test_malformed_yaml_names_the_problem(tmp_path):
    good = {"start": list(NEUTRAL_Q), "goal_ik": [list(NEUTRAL_Q)],
            "goal_pose": {"frame": "panda_hand", "position_xyz": [0.5, 0, 0.5], "quaternion_wxyz": [0, 1, 0, 0]},
            "obstacles": {"cuboid": {"c": {"dims": [0.1, 0.1, 0.1], "pose": [0.5, 0, 0, 1, 0, 0, 0]}}}}
    assert len(parse_robometrics({"s": [good]}).problems) == 1
    with pytest.raises(FormatError, match="unknown obstacle type.*sphere"):
        parse_robometrics({"s": [{**good, "obstacles": {"sphere": {}}}]})
    with pytest.raises(FormatError, match=r"s\[0\]: missing 'start'"):
        parse_robometrics({"s": [{k: v for k, v in good.items() if k != "start"}]})
    with pytest.raises(FormatError, match="cuboid c dims: expected 3"):
        parse_robometrics({"s": [{**good, "obstacles": {"cuboid": {"c": {"dims": [1, 2], "pose": [0] * 7}}}}]})
    with pytest.raises(FormatError, match="unknown goal frame 'tool0'"):
        parse_robometrics({"s": [{**good, "goal_pose": {**good["goal_pose"], "frame": "tool0"}}]})
    path = tmp_path / "bad.yaml"
    path.write_text("a: [1, 2\n")
    with pytest.raises(FormatError, match="not valid YAML"):
        read_robometrics(str(path))
    path.write_text(yaml.safe_dump([1, 2]))
    with pytest.raises(FormatError, match="expected a mapping"):
        read_robometrics(str(path))
