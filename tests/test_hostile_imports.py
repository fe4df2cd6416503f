"""Files handed to `seeder-data import`: broken problems (NaN, a zero quaternion, a start at 10 rad, goal IK
far outside the limits or not reaching the goal) are refused in one line naming the problem, before any
store is written; a goal a few hundredths of a radian past our limits (as MotionBenchMaker has) imports,
flagged."""

import os

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.store.dataset import open_dataset
from pipelines.cli import app

runner = CliRunner()
ROBOT = default_robot()
FIXTURE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "mpinets_sample.hdf5")


def _doc(start=NEUTRAL_Q, goal_q=NEUTRAL_Q + [0.4, 0.3, 0, 0.2, 0, 0, 0], pose=None, ik=None, box_quat=(1, 0, 0, 0)):
    """One robometrics set ``cubby_x`` of two problems, the second one as given (the first is fine)."""
    pose = ROBOT.ee_pose(goal_q) if pose is None else np.asarray(pose, float)
    box = {"dims": [0.1, 0.1, 0.1], "pose": [0.0, 0.6, 0.8, *box_quat]}

    def problem(start, pose, ik):
        return {"start": np.asarray(start, float).tolist(), "goal_ik": np.asarray(ik, float).tolist(),
                "obstacles": {"cuboid": {"box": box}},
                "goal_pose": {"frame": "panda_hand", "position_xyz": pose[:3].tolist(),
                              "quaternion_wxyz": pose[3:].tolist()}}

    fine = NEUTRAL_Q + [0.4, 0.3, 0, 0.2, 0, 0, 0]
    return {"cubby_x": [problem(NEUTRAL_Q, ROBOT.ee_pose(fine), [fine]),
                        problem(start, pose, [goal_q] if ik is None else ik)]}


def _refused(tmp_path, args, message):
    res = runner.invoke(app, args + ["--out", str(tmp_path / "o.zarr")])
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error:"), res.output
    assert message in lines[0], lines[0]
    assert not (tmp_path / "o.zarr").exists()


far, ten = NEUTRAL_Q.copy(), NEUTRAL_Q.copy()
far[2] = 4.0  # joint 3: 1.10 rad past its upper limit 2.8973
ten[0] = 10.0


@pytest.mark.parametrize("doc, message", [
    (_doc(pose=[0.4, 0.1, 0.5, 0, 0, 0, 0]), "cubby_x[1]: goal orientation is a zero quaternion"),
    (_doc(start=ten), "cubby_x[1]: start has joint 1 at 10.0000 rad, 7.103 rad outside"),
    (_doc(goal_q=far), "cubby_x[1]: goal_ik has joint 3 at 4.0000 rad, 1.103 rad outside the limits"),
    (_doc(ik=[NEUTRAL_Q]), "cubby_x[1]: goal_ik 0 misses the goal pose by"),
    (_doc(box_quat=(0, 0, 0, 0)), "cubby_x[0]: an obstacle orientation (cuboid_quats) is a zero"),
])
def test_broken_robometrics_problems_are_refused(tmp_path, doc, message):
    (tmp_path / "in.yaml").write_text(yaml.safe_dump(doc))
    _refused(tmp_path, ["import", "robometrics", str(tmp_path / "in.yaml")], message)


@pytest.mark.parametrize("key, where, value, message", [
    ("goal_pose_right_gripper", (1, 0), np.nan, "goal pose is not finite"),
    ("global_solutions", (1, 0, 0), 10.0, "start has joint 1 at 10.0000 rad"),
])
def test_broken_mpinets_rows_are_refused(tmp_path, key, where, value, message):
    with h5py.File(FIXTURE) as f, h5py.File(tmp_path / "in.hdf5", "w") as g:
        for k in f:
            x = f[k][()][:3].copy()
            if k == key:
                x[where] = value  # the second row: its goal's x, or its start's first joint
            g.create_dataset(k, data=x)
        labels = [f"{a.decode()}_{b.decode()}" for a, b in zip(f["scene_type"][()][:2], f["problem_type"][()][:2])]
    k = labels[:1].count(labels[1])  # the row's place in its set
    _refused(tmp_path, ["import", "mpinets", str(tmp_path / "in.hdf5")], f"{labels[1]}[{k}]: {message}")


def test_a_goal_just_past_our_limits_imports_flagged(tmp_path):
    goal = NEUTRAL_Q.copy()
    goal[3] = -0.0428  # MotionBenchMaker table_under_pick 0003's joint 4; our upper limit is -0.0698
    (tmp_path / "in.yaml").write_text(yaml.safe_dump(_doc(goal_q=goal)))
    res = runner.invoke(app, ["import", "robometrics", str(tmp_path / "in.yaml"), "--out", str(tmp_path / "o.zarr")])
    assert res.exit_code == 0, res.output
    assert "start 0, goal 1" in res.stdout
    ds = open_dataset(str(tmp_path / "o.zarr"))
    np.testing.assert_array_equal(ds.root["problems/goal_outside_limits"][...], [False, True])
    np.testing.assert_array_equal(ds.root["problems/start_outside_limits"][...], [False, False])
    assert ds.attrs["counts"]["goal_outside_limits"] == 1
    np.testing.assert_allclose(ds.problem(1).goal_q, goal)
