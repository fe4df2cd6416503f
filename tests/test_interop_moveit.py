"""MoveIt / MotionBenchMaker scene + request YAML: parsing, FK goals, flags, archives, round trip, errors."""

import io
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli_checks import fails, ok

from datagen.interop import FormatError, moveit
from datagen.interop.moveit import ACM_LINKS, ACM_ROWS, parse_request, parse_scene, read_moveit, write_moveit
from datagen.robot.model import default_robot
from datagen.robot.transforms import quat_angle
from datagen.store.dataset import open_dataset, validate_structure

MBM = Path(__file__).resolve().parent / "data" / "mbm"  # 2 MotionBenchMaker sets x 2 problems


def _box(name, dims, position, orientation, pose=None, kind="box"):
    obj = {"id": name, "primitives": [{"type": kind, "dimensions": dims}],
           "primitive_poses": [{"position": position, "orientation": orientation}]}
    return {**obj, "pose": pose} if pose else obj


def _same(a, b, tol=1e-6):
    """Same problems in the same order: starts, goal_q, goal poses (either quaternion sign), primitives."""
    assert len(a.problems) == len(b.problems) and a.labels == b.labels
    for p, q in zip(a.problems, b.problems):
        np.testing.assert_allclose(p.start_q, q.start_q, atol=tol)
        np.testing.assert_allclose(p.goal_q, q.goal_q, atol=tol)
        np.testing.assert_allclose(p.goal_pose[:3], q.goal_pose[:3], atol=tol)
        assert quat_angle(p.goal_pose[3:], q.goal_pose[3:]) <= tol
        sa, sb = a.scenes[p.scene], b.scenes[q.scene]
        for name in ("cuboid_centers", "cuboid_dims", "cylinder_centers", "cylinder_radii", "cylinder_heights"):
            np.testing.assert_allclose(getattr(sa, name), getattr(sb, name), atol=tol, err_msg=name)
        for name in ("cuboid_quats", "cylinder_quats"):
            assert np.all(quat_angle(getattr(sa, name), getattr(sb, name)) < 1e-5), name


def test_object_pose_composed_with_primitive_pose_and_cylinder_height_radius():
    s45 = np.sqrt(0.5)
    doc = {"world": {"collision_objects": [
        # object at (1, 0, 0) turned 90° about z; its box 0.5 m along the object's x -> world (1, 0.5, 0)
        _box("shelf", [0.1, 0.2, 0.3], [0.5, 0, 0], [0, 0, 0, 1],
             pose={"position": [1.0, 0, 0], "orientation": [0, 0, s45, s45]}),
        # MoveIt's cylinder dimensions are [height, radius]; the mapping form of a pose is read too
        _box("can", [0.3, 0.05], {"x": 0.2, "y": -0.1, "z": 0.4}, {"x": 0, "y": 0, "z": 0, "w": 1}, kind="cylinder"),
    ]}}
    s = parse_scene(doc)
    np.testing.assert_allclose(s.cuboid_centers, [[1.0, 0.5, 0.0]], atol=1e-12)
    np.testing.assert_allclose(s.cuboid_quats, [[s45, 0, 0, s45]], atol=1e-12)
    np.testing.assert_allclose(s.cuboid_dims, [[0.1, 0.2, 0.3]])
    np.testing.assert_allclose(s.cylinder_heights, [0.3])
    np.testing.assert_allclose(s.cylinder_radii, [0.05])
    np.testing.assert_allclose(s.cylinder_centers, [[0.2, -0.1, 0.4]])
    assert s.kind == "external"


def test_fixture_quaternions_xyzw_to_wxyz_and_cylinders():
    s = parse_scene(yaml.safe_load((MBM / "cage_panda" / "scene0001.yaml").read_text()))
    assert s.n_cuboids == 8 and s.n_cylinders == 0
    # Cube1: position as written, orientation (0, 0, -0.03996, 0.99920) xyzw -> wxyz
    np.testing.assert_allclose(s.cuboid_centers[0], [0.7444402652852363, -0.1411031622851692, 0.2599367587044526])
    np.testing.assert_allclose(s.cuboid_quats[0], [0.999201106504633, 0, 0, -0.03996434360673529], atol=1e-12)
    np.testing.assert_allclose(s.cuboid_dims[0], [0.07, 0.07, 0.07])
    t = parse_scene(yaml.safe_load((MBM / "table_pick_panda" / "scene0001.yaml").read_text()))
    assert t.n_cylinders == 2  # Can1 [0.12, 0.03], Object1 [0.35, 0.05]
    np.testing.assert_allclose(t.cylinder_heights, [0.12, 0.35])
    np.testing.assert_allclose(t.cylinder_radii, [0.03, 0.05])


def test_request_reads_arm_joints_by_name():
    names = [f"panda_joint{i}" for i in (3, 1, 2, 7, 5, 4, 6)]
    doc = {"start_state": {"joint_state": {"name": ["panda_finger_joint1", *names],
                                           "position": [0.065, 3.0, 1.0, 2.0, 7.0, 5.0, 4.0, 6.0]}},
           "goal_constraints": [{"joint_constraints": [{"joint_name": n, "position": -float(n[-1])}
                                                       for n in names]}]}
    start, goal = parse_request(doc)
    np.testing.assert_array_equal(start, np.arange(1.0, 8.0))
    np.testing.assert_array_equal(goal, -np.arange(1.0, 8.0))


def test_fixture_problems_goals_are_fk_of_the_joint_goal():
    data = read_moveit(str(MBM))
    assert data.labels == ["cage_panda"] * 2 + ["table_pick_panda"] * 2
    assert len(data.scenes) == 4 and {s.kind for s in data.scenes} == {"external"}
    req = yaml.safe_load((MBM / "cage_panda" / "request0001.yaml").read_text())
    goal = {c["joint_name"]: c["position"] for c in req["goal_constraints"][0]["joint_constraints"]}
    p = data.problems[0]
    np.testing.assert_array_equal(p.goal_q, [goal[f"panda_joint{i}"] for i in range(1, 8)])
    np.testing.assert_array_equal(p.start_q, req["start_state"]["joint_state"]["position"][:7])
    robot = default_robot()
    for p in data.problems:
        np.testing.assert_allclose(p.goal_pose, robot.ee_pose(p.goal_q), atol=1e-12)
        np.testing.assert_array_equal(p.goal_ik, p.goal_q[None])


def _tar(path: Path, members: dict[str, bytes], link: str | None = None) -> Path:
    with tarfile.open(path, "w:bz2") as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
        if link:
            info = tarfile.TarInfo(link)
            info.type, info.linkname = tarfile.SYMTYPE, "/etc/passwd"
            tar.addfile(info)
    return path


def _members(root: Path = MBM, prefix: str = "problems") -> dict[str, bytes]:
    return {f"{prefix}/{f.parent.name}/{f.name}": f.read_bytes() for f in sorted(root.glob("*/*.yaml"))}


def test_tar_bz2_reads_like_the_folder_without_following_links(tmp_path):
    # MotionBenchMaker's layout: problems/<set>/sceneNNNN.yaml; a link and a stray file are skipped
    path = _tar(tmp_path / "problems.tar.bz2", {**_members(), "problems/README.md": b"x"},
                link="problems/cage_panda/scene0009.yaml")
    _same(read_moveit(str(path)), read_moveit(str(MBM)), tol=0)
    bad = _tar(tmp_path / "up.tar.bz2", {"problems/../scene0001.yaml": b"{}"})
    with pytest.raises(FormatError, match="unsafe member path"):
        read_moveit(str(bad))
    (tmp_path / "junk.tar.bz2").write_bytes(b"not bzip2")
    with pytest.raises(FormatError, match="not a readable .tar.bz2 archive"):
        read_moveit(str(tmp_path / "junk.tar.bz2"))


def test_tar_bz2_unpacked_size_is_capped(tmp_path, monkeypatch):
    path = _tar(tmp_path / "big.tar.bz2", {"s/scene0001.yaml": b" " * 200_000, "s/request0001.yaml": b"{}"})
    monkeypatch.setattr(moveit, "MAX_ARCHIVE_BYTES", 100_000)
    with pytest.raises(FormatError, match="unpacks to more than"):
        read_moveit(str(path))
    monkeypatch.setattr(moveit, "MAX_ARCHIVE_BYTES", 1 << 30)
    monkeypatch.setattr(moveit, "MAX_FILE_BYTES", 100_000)
    with pytest.raises(FormatError, match=r"big.tar.bz2:s/scene0001.yaml: 200000 bytes"):
        read_moveit(str(path))


def test_sphere_is_refused_naming_file_and_object():
    doc = {"world": {"collision_objects": [_box("ball", [0.1], [0.5, 0, 0.5], [0, 0, 0, 1], kind="sphere")]}}
    with pytest.raises(FormatError) as e:
        parse_scene(doc, "set/scene0007.yaml")
    assert str(e.value) == ("set/scene0007.yaml: object 'ball' is a sphere: spheres are not a primitive of "
                            "seeder scenes yet (boxes and cylinders only)")


def test_content_that_would_be_misplaced_or_dropped_is_refused():
    box = _box("b", [0.1, 0.1, 0.1], [0.5, 0, 0.5], [0, 0, 0, 1])
    moved = {"multi_dof_joint_state": {"joint_names": ["virtual_joint"],
                                       "transforms": [{"translation": [0, 0, 1], "rotation": [0, 0, 0, 1]}]}}
    for doc, message in [
        ({"robot_state": moved, "world": {"collision_objects": [box]}}, "moves the robot base off the world origin"),
        ({"world": {"collision_objects": [{**box, "header": {"frame_id": "panda_hand"}}]}}, "frame 'panda_hand'"),
        ({"world": {"collision_objects": [{**box, "meshes": [{"vertices": []}]}]}}, "meshes are not supported"),
    ]:
        with pytest.raises(FormatError, match=message):
            parse_scene(doc, "s.yaml")
    start = {"joint_state": {"name": [f"panda_joint{i}" for i in range(1, 8)], "position": [0.0] * 7}}
    pose_goal = {"position_constraints": [{"link_name": "panda_hand"}]}
    with pytest.raises(FormatError, match="not a joint configuration"):
        parse_request({"start_state": start, "goal_constraints": [pose_goal]})
    with pytest.raises(FormatError, match="2 goal constraints"):
        parse_request({"start_state": start, "goal_constraints": [pose_goal, pose_goal]})


def test_import_flags_export_round_trip(tmp_path):
    store = tmp_path / "mbm.zarr"
    text = ok(["import", "moveit", str(MBM), "--out", str(store)])
    # at our 0.04 m fingers the goal of cage 0001 touches the cube it grasps: flagged, kept
    assert "4 problems on 4 scenes" in text and "cage_panda 2, table_pick_panda 2" in text
    assert "start collides 0, goal collides 1" in text
    ds = open_dataset(str(store))
    assert validate_structure(ds) == []
    np.testing.assert_array_equal(ds.root["problems/goal_collides"][...], [True, False, False, False])
    assert list(ds.root["problems/label"].attrs["labels"]) == ["cage_panda", "table_pick_panda"]
    assert ds.attrs["config"]["import"]["format"] == "moveit"

    out = tmp_path / "export"
    assert "4 problems" in ok(["export", "moveit", str(store), "--out", str(out)])
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [
        "cage_panda", *(f"cage_panda/{k}{n}.yaml" for k in ("request", "scene") for n in ("0001", "0002")),
        "table_pick_panda", *(f"table_pick_panda/{k}{n}.yaml" for k in ("request", "scene") for n in ("0001", "0002"))]
    # MoveIt's field layout, with the Panda's collision matrix and our finger width
    scene = yaml.safe_load((out / "cage_panda" / "scene0001.yaml").read_text())
    fixture = yaml.safe_load((MBM / "cage_panda" / "scene0001.yaml").read_text())
    assert set(scene) == set(fixture) and scene["allowed_collision_matrix"] == fixture["allowed_collision_matrix"]
    assert list(ACM_LINKS) == fixture["allowed_collision_matrix"]["entry_names"] and len(ACM_ROWS) == 11
    assert set(scene["world"]["collision_objects"][0]) == set(fixture["world"]["collision_objects"][0])
    request = yaml.safe_load((out / "cage_panda" / "request0001.yaml").read_text())
    assert set(request) - {"planner_id"} <= set(yaml.safe_load((MBM / "cage_panda" / "request0001.yaml").read_text()))
    assert request["start_state"]["joint_state"]["position"][7:] == [0.04, 0.04]
    assert not any("&id" in f.read_text() for f in out.rglob("*.yaml"))  # no YAML anchors / aliases

    _same(read_moveit(str(out)), read_moveit(str(MBM)))
    again = tmp_path / "again.zarr"
    ok(["import", "moveit", str(out), "--out", str(again)])
    from pipelines.interop import dataset_set

    _same(dataset_set(open_dataset(str(again))), dataset_set(ds))
    np.testing.assert_array_equal(open_dataset(str(again)).root["problems/goal_collides"][...], [1, 0, 0, 0])

    # never replaced without --overwrite; with it, only a folder of what this export writes
    fails(["export", "moveit", str(store), "--out", str(out)], "exists; pass --overwrite")
    ok(["export", "moveit", str(store), "--out", str(out), "--overwrite"])
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    fails(["export", "moveit", str(store), "--out", str(tmp_path / "mine"), "--overwrite"], "not replacing it")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_unlabelled_problems_go_into_one_folder(tmp_path):
    data = read_moveit(str(MBM))
    write_moveit(str(tmp_path / "flat"), data, by_label=False)
    assert sorted(p.name for p in (tmp_path / "flat").iterdir()) == [
        *(f"request000{n}.yaml" for n in range(1, 5)), *(f"scene000{n}.yaml" for n in range(1, 5))]
    back = read_moveit(str(tmp_path / "flat"))
    assert back.labels == ["flat"] * 4  # a folder of pairs: the set is named after it
    _same(back, type(data)(data.scenes, data.problems, ["flat"] * 4))
    with pytest.raises(FormatError, match="cannot be a folder name"):
        write_moveit(str(tmp_path / "bad"), type(data)(data.scenes, data.problems[:1], ["../up"]))


def test_bad_input_is_one_line_naming_the_file(tmp_path):
    def copy(name: str) -> Path:
        dst = tmp_path / name
        shutil.copytree(MBM, dst)
        return dst

    out = ["--out", str(tmp_path / "o.zarr")]
    d = copy("pair")
    (d / "cage_panda" / "request0003.yaml").unlink()
    assert fails(["import", "moveit", str(d), *out], "request0003.yaml: missing").startswith(
        f"error: {d / 'cage_panda' / 'request0003.yaml'}: missing (the pair of")
    d = copy("joint")
    req = yaml.safe_load((d / "cage_panda" / "request0001.yaml").read_text())
    req["goal_constraints"][0]["joint_constraints"] = [c for c in req["goal_constraints"][0]["joint_constraints"]
                                                       if c["joint_name"] != "panda_joint4"]
    (d / "cage_panda" / "request0001.yaml").write_text(yaml.safe_dump(req))
    fails(["import", "moveit", str(d), *out], "request0001.yaml: goal_constraints[0] lacks joint(s) panda_joint4")
    d = copy("cone")
    text = (d / "table_pick_panda" / "scene0002.yaml").read_text()
    (d / "table_pick_panda" / "scene0002.yaml").write_text(text.replace("type: cylinder", "type: cone", 1))
    fails(["import", "moveit", str(d), *out], "scene0002.yaml: object ")
    fails(["import", "moveit", str(d), *out], "unknown primitive type 'cone' (expected box, cylinder)")
    d = copy("sphere")
    (d / "cage_panda" / "scene0003.yaml").write_text(yaml.safe_dump(
        {"world": {"collision_objects": [_box("ball", [0.1], [0.5, 0, 0.5], [0, 0, 0, 1], kind="sphere")]}}))
    fails(["import", "moveit", str(d), *out], "scene0003.yaml: object 'ball' is a sphere")
    d = copy("yaml")
    (d / "cage_panda" / "scene0001.yaml").write_text("world: [1, 2\n")
    fails(["import", "moveit", str(d), *out], "scene0001.yaml: not valid YAML")
    (tmp_path / "empty").mkdir()
    fails(["import", "moveit", str(tmp_path / "empty"), *out], "no sceneNNNN.yaml / requestNNNN.yaml pairs")
    fails(["import", "moveit", str(tmp_path / "none"), *out], "no folder or .tar.bz2 at")
    (tmp_path / "x.yaml").write_text("{}")
    fails(["import", "moveit", str(tmp_path / "x.yaml"), *out], "expected a folder or a .tar.bz2")
    assert not (tmp_path / "o.zarr").exists()
