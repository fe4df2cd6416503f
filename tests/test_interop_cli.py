"""``seeder-data import`` / ``export``: stores from files and back, flags, views, refusals, errors."""

from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from cli_checks import fails, ok

from datagen.interop.mpinets import read_mpinets, resample
from datagen.interop.robometrics import read_robometrics
from datagen.robot.derivatives import finite_differences
from datagen.robot.ik import solve_ik
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.robot.transforms import quat_angle
from datagen.store.dataset import (
    SCHEMA,
    VERSION,
    DatasetWriter,
    normalization,
    open_dataset,
    robot_attrs,
    scenes_to_columns,
    validate_structure,
)
from datagen.store.splits import SPLITS
from datagen.world.scene import Scene
from datagen.world.types import T_WAYPOINTS, Problem
from pipelines.interop import extra_arrays

FIXTURES = Path(__file__).resolve().parent / "data"
LABELS = ["tabletop_neutral_start", "tabletop_task_oriented", "bookshelf_small_panda"]


def _scenes() -> list[Scene]:
    # 12 cuboids: names cube00..cube11 must come back in order; the second scene is no family of ours
    k = np.arange(12)
    table = Scene(kind="tabletop", cuboid_centers=np.c_[0.5 + 0.05 * k, 0.6 - 0.1 * k, np.full(12, 0.05)],
                  cuboid_dims=np.tile([0.04, 0.05, 0.1], (12, 1)), cuboid_quats=np.tile([1.0, 0, 0, 0], (12, 1)),
                  cylinder_centers=np.array([[0.7, -0.5, 0.2]]), cylinder_radii=np.array([0.04]),
                  cylinder_heights=np.array([0.3]), cylinder_quats=np.array([[0.9238795, 0.3826834, 0, 0]]))
    shelf = Scene.from_primitives("external")
    shelf = Scene(**{**shelf.__dict__, "cuboid_centers": np.array([[0.8, 0.0, 0.5], [0.8, 0.4, 0.3]]),
                     "cuboid_dims": np.array([[0.3, 0.6, 0.02], [0.3, 0.02, 0.6]]),
                     "cuboid_quats": np.array([[1.0, 0, 0, 0], [0.7071068, 0, 0, 0.7071068]])})
    return [table, shelf]


def _problems(robot) -> list[Problem]:
    rng = np.random.default_rng(np.random.SeedSequence(7))
    lim = robot.limits
    out = []
    for scene in (0, 0, 1):
        start, goal = (lim.lower + (lim.upper - lim.lower) * rng.uniform(0.3, 0.7, 7) for _ in range(2))
        other = solve_ik(robot, robot.ee_pose(goal), rng, seeds=goal[None] + 0.3)[0]  # a second IK solution
        out.append(Problem(scene=scene, start_q=start, goal_pose=robot.ee_pose(goal), goal_q=goal,
                           goal_ik=np.stack([goal, other]), origin="base"))
    return out


def _write_store(path: Path, scenes: list[Scene], problems: list[Problem], labels: list[str]) -> None:
    """A store written straight through the dataset writer (no pipeline): straight-line trajectories."""
    P, S, G, M, H = len(problems), len(scenes), 2, 4, 16
    traj = np.stack([np.linspace(p.start_q, p.goal_q, T_WAYPOINTS) for p in problems])
    cols = {f"scenes/{k}": v for k, v in scenes_to_columns(scenes).items()}
    cols["scenes/split"] = np.full(S, SPLITS.index("test"), np.int8)
    attrs = {"schema": SCHEMA, "version": VERSION, "robot": robot_attrs(), "config": {}, "seed": 0,
             "package_version": "test", "counts": {"scenes": S, "problems": P, "views": 0},
             "render_backend": "none", "normalization": normalization(traj)}
    names = list(dict.fromkeys(labels))
    w = DatasetWriter(str(path), {"scenes": S, "problems": P, "views": 0},
                      {"K": cols["scenes/cuboid_centers"].shape[1], "C": cols["scenes/cylinder_centers"].shape[1],
                       "G": G, "M": M, "H": H, "W": H}, attrs,
                      extra={"problems/label": extra_arrays(names)["problems/label"]})
    w.append({**cols, "problems/scene": np.array([p.scene for p in problems], np.int32),
              "problems/origin": np.zeros(P, np.int8), "problems/start_q": np.stack([p.start_q for p in problems]),
              "problems/goal_pose": np.stack([p.goal_pose for p in problems]),
              "problems/goal_q": np.stack([p.goal_q for p in problems]),
              "problems/goal_ik": np.stack([p.goal_ik for p in problems]),
              "problems/n_goal_ik": np.full(P, G, np.int32),
              "problems/trajectory": traj.astype(np.float32), "problems/dt": np.full(P, 0.1),
              "problems/graph_planner": np.zeros(P, bool), "problems/solve_time": np.zeros(P, np.float32),
              "problems/iterations": np.zeros(P, np.int32), "problems/views": np.full((P, M), -1, np.int32),
              "problems/label": np.array([names.index(x) for x in labels], np.int32),
              "views/scene": np.zeros(0, np.int32), "views/depth": np.zeros((0, H, H), np.uint16),
              "views/K": np.zeros((0, 3, 3)), "views/T_base_cam": np.zeros((0, 4, 4))})
    w.close()


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    robot = default_robot()
    path = tmp_path_factory.mktemp("interop") / "hand.zarr"
    _write_store(path, _scenes(), _problems(robot), LABELS)
    return path


def _same_problems(a, b, tol=1e-6):
    """Problems of two ImportedSet-like sources: start, goal pose (either quaternion sign), goal_q, scenes."""
    assert len(a.problems) == len(b.problems)
    for p, q in zip(a.problems, b.problems):
        np.testing.assert_allclose(p.start_q, q.start_q, atol=tol)
        np.testing.assert_allclose(p.goal_pose[:3], q.goal_pose[:3], atol=tol)
        assert quat_angle(p.goal_pose[3:], q.goal_pose[3:]) < tol
        np.testing.assert_allclose(p.goal_q, q.goal_q, atol=tol)
        sa, sb = a.scenes[p.scene], b.scenes[q.scene]
        assert sa.kind == sb.kind
        for name in ("cuboid_centers", "cuboid_dims", "cuboid_quats", "cylinder_centers", "cylinder_radii",
                     "cylinder_heights", "cylinder_quats"):
            np.testing.assert_allclose(getattr(sa, name), getattr(sb, name), atol=tol, err_msg=name)


def test_robometrics_export_import_round_trip(store, tmp_path):
    from pipelines.interop import dataset_set

    ours = dataset_set(open_dataset(str(store)))
    for frame in ("right_gripper", "panda_hand"):
        out = tmp_path / f"{frame}.yaml"
        assert "3 problems" in ok(["export", "robometrics", str(store), "--out", str(out), "--frame", frame])
        doc = yaml.safe_load(out.read_text())
        assert list(doc) == LABELS and doc[LABELS[0]][0]["goal_pose"]["frame"] == frame
        back = read_robometrics(str(out))
        _same_problems(ours, back)
        assert back.labels == LABELS
        np.testing.assert_allclose(back.problems[2].goal_ik, ours.problems[2].goal_ik, atol=1e-12)
    # and into a store again: same problems, labels kept per problem, all in the test split
    zarr_out = tmp_path / "again.zarr"
    text = ok(["import", "robometrics", str(tmp_path / "right_gripper.yaml"), "--out", str(zarr_out)])
    assert "3 problems on 2 scenes" in text and "bookshelf_small_panda 1" in text
    ds = open_dataset(str(zarr_out))
    again = dataset_set(ds)
    _same_problems(ours, again)
    assert again.labels == LABELS and [ds.problem_split(j) for j in range(3)] == ["test"] * 3
    assert ds.scene(1).kind == "external" and validate_structure(ds) == []
    assert "straight line" in ds["problems/trajectory"].attrs["source"]
    # never overwritten without --overwrite
    fails(["import", "robometrics", str(tmp_path / "right_gripper.yaml"), "--out", str(zarr_out)],
          "exists; pass --overwrite")
    fails(["export", "robometrics", str(store), "--out", str(tmp_path / "panda_hand.yaml")], "exists")


def test_mpinets_export_import_round_trip(store, tmp_path):
    from pipelines.interop import dataset_set

    ours = dataset_set(open_dataset(str(store)))
    out = tmp_path / "seeder.hdf5"
    ok(["export", "mpinets", str(store), "--out", str(out), "--solutions", "hybrid_solutions"])
    with h5py.File(out) as f:
        assert f["hybrid_solutions"].shape == (3, 50, 7) and "global_solutions" not in f
    back = read_mpinets(str(out), "hybrid_solutions")
    _same_problems(ours, back)
    assert back.labels == LABELS
    np.testing.assert_allclose(back.trajectories, [resample(t, 50) for t in ours.trajectories], atol=1e-6)
    # imported: the file's solution, resampled back to 32 waypoints, timed within the limits
    zarr_out = tmp_path / "mp.zarr"
    ok(["import", "mpinets", str(out), "--out", str(zarr_out), "--solutions", "hybrid_solutions", "--split", "val"])
    ds = open_dataset(str(zarr_out))
    _same_problems(ours, dataset_set(ds))
    assert ds.problem_split(0) == "val" and "hybrid_solutions" in ds.attrs["trajectory_source"]
    q = ds["problems/trajectory"][...].astype(np.float64)
    np.testing.assert_allclose(q, ours.trajectories, atol=1e-6)
    lim = default_robot().limits
    for j in range(3):
        v, a, jerk = finite_differences(q[j], float(ds["problems/dt"][j]))
        assert np.all(np.abs(v) <= lim.velocity * (1 + 1e-6)) and np.all(np.abs(a) <= lim.acceleration * (1 + 1e-6))
        assert np.all(np.abs(jerk) <= lim.jerk * (1 + 1e-6))


def _flag_doc(robot) -> dict:
    """Two sets: a box around the goal hand (goal collides), and MπNet's mounting plate under the base
    (the fixed base resting on its mount: not a collision), with no goal_ik (IK fills it)."""
    goal_q = NEUTRAL_Q + np.array([0.4, 0.3, 0.0, 0.2, 0.0, 0.0, 0.0])
    hand = robot.ee_pose(goal_q)
    box = {"dims": [0.05, 0.05, 0.05], "pose": [*hand[:3].tolist(), 1.0, 0, 0, 0]}
    plate = {"dims": [0.73, 0.65, 0.02], "pose": [0.0, 0.0, -0.01, 1.0, 0, 0, 0]}

    def problem(obstacles, ik):
        return {"start": NEUTRAL_Q.tolist(), "goal_ik": ik, "obstacles": {"cuboid": obstacles},
                "goal_pose": {"frame": "panda_hand", "position_xyz": hand[:3].tolist(),
                              "quaternion_wxyz": hand[3:].tolist()}}

    return {"cubby_box": [problem({"box": box}, [goal_q.tolist()])],
            "tabletop_plate": [problem({"plate": plate}, [])]}


def test_import_flags_collisions_and_renders_views(tmp_path):
    robot = default_robot()
    src = tmp_path / "flags.yaml"
    src.write_text(yaml.safe_dump(_flag_doc(robot)))
    text = ok(["import", "robometrics", str(src), "--out", str(tmp_path / "f.zarr")])
    assert "start collides 0, goal collides 1" in text
    ds = open_dataset(str(tmp_path / "f.zarr"))
    np.testing.assert_array_equal(ds.root["problems/start_collides"][...], [False, False])
    np.testing.assert_array_equal(ds.root["problems/goal_collides"][...], [True, False])
    assert list(ds.root["problems/label"].attrs["labels"]) == ["cubby_box", "tabletop_plate"]
    assert [ds.scene(i).kind for i in range(2)] == ["cubby", "tabletop"]
    # the goal the file left without IK got one that reaches the pose
    p = ds.problem(1)
    assert np.linalg.norm(robot.ee_pose(p.goal_q)[:3] - p.goal_pose[:3]) < 1e-4
    # views: as many as the summary says, and every view listed shows the goal
    from render.visibility import goal_visible

    assert f"views kept: {ds.n_views} " in text
    for j in range(ds.n_problems):
        for v in ds.views_of(j):
            assert goal_visible(v, ds.problem(j).goal_pose[None, :3])[0]
    assert ds.attrs["counts"]["goal_collides"] == 1 and ds.attrs["config"]["import"]["format"] == "robometrics"


def test_fixture_rows_of_a_tabletop_scene_are_not_flagged_for_the_mount(tmp_path):
    # MπNet's own tabletop scenes carry the plate the robot stands on; only the fixed base touches it
    with h5py.File(FIXTURES / "mpinets_sample.hdf5") as f, h5py.File(tmp_path / "two.hdf5", "w") as g:
        rows = [i for i, t in enumerate(f["scene_type"][()]) if t == b"tabletop"][:2]
        for key in f:
            g.create_dataset(key, data=f[key][()][rows])
    text = ok(["import", "mpinets", str(tmp_path / "two.hdf5"), "--out", str(tmp_path / "two.zarr")])
    assert "2 problems on 1 scenes" in text and "start collides 0, goal collides 0" in text
    # the file's straight-line rows are placeholders, not expert solutions: validate checks the views only
    assert "imported placeholder trajectories not checked" in ok(["validate", str(tmp_path / "two.zarr")])


def test_malformed_and_missing_inputs(tmp_path):
    src = FIXTURES / "mpinets_sample.hdf5"
    with h5py.File(src) as f, h5py.File(tmp_path / "bad.hdf5", "w") as g:
        for key in f:
            if key != "cuboid_dims":
                g.create_dataset(key, data=f[key][()])
    fails(["import", "mpinets", str(tmp_path / "bad.hdf5"), "--out", str(tmp_path / "o.zarr")],
          "missing dataset 'cuboid_dims'")
    fails(["import", "mpinets", str(src), "--out", str(tmp_path / "o.zarr"), "--solutions", "best"],
          "unknown solution dataset 'best'")
    doc = _flag_doc(default_robot())
    doc["cubby_box"][0]["obstacles"]["sphere"] = {"ball": {"radius": 0.1}}
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(doc))
    fails(["import", "robometrics", str(tmp_path / "bad.yaml"), "--out", str(tmp_path / "o.zarr")],
          "unknown obstacle type(s) sphere")
    (tmp_path / "empty.yaml").write_text(yaml.safe_dump({"cubby_none": []}))
    fails(["import", "robometrics", str(tmp_path / "empty.yaml"), "--out", str(tmp_path / "o.zarr")], "no problems")
    fails(["import", "robometrics", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o.zarr")], "no file at")
    fails(["export", "robometrics", str(tmp_path / "none.zarr"), "--out", str(tmp_path / "x.yaml")], "no dataset at")
    assert not (tmp_path / "o.zarr").exists()
