"""``seeder-bench run-all``: a runs file's entries run in order into one folder, as `run` runs each; entries
that take a checkpoint are skipped without one; a bad runs file is a one-line error."""

import sqlite3

import numpy as np
import pytest
from typer.testing import CliRunner

from benchmark.cli import app
from benchmark.results import DB_NAME
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.store.dataset import ARRAYS, DatasetWriter, scenes_to_columns
from datagen.store.splits import SPLITS
from datagen.world.scene import Cuboid, Scene

CLI = CliRunner()


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    """Two test-split problems near the neutral pose in one tabletop scene (a box out of the arm's way),
    straight lines as expert trajectories, no views (the runs here use the mesh observation)."""
    path = str(tmp_path_factory.mktemp("runs") / "ds.zarr")
    robot = default_robot()
    scene = Scene.from_primitives("tabletop", [Cuboid(np.array([-0.6, 0.0, 0.2]), np.array([0.1, 0.1, 0.1]))])
    cols = {f"scenes/{k}": v for k, v in scenes_to_columns([scene]).items()}
    cols["scenes/split"] = np.array([SPLITS.index("test")])
    P = 2
    q0 = np.tile(NEUTRAL_Q, (P, 1))
    q1 = q0 + np.random.default_rng(0).uniform(-0.3, 0.3, (P, 7))
    traj = np.linspace(q0, q1, 32, axis=1)
    blocks = {**cols, "problems/scene": np.zeros(P), "problems/origin": np.zeros(P), "problems/start_q": q0,
              "problems/goal_pose": robot.ee_pose(q1), "problems/goal_q": q1, "problems/goal_ik": q1[:, None],
              "problems/n_goal_ik": np.ones(P), "problems/trajectory": traj, "problems/dt": np.full(P, 0.1),
              "problems/graph_planner": np.zeros(P), "problems/solve_time": np.zeros(P),
              "problems/iterations": np.zeros(P), "problems/views": np.full((P, 4), -1),
              "views/scene": np.zeros(0), "views/depth": np.zeros((0, 16, 16)), "views/K": np.zeros((0, 3, 3)),
              "views/T_base_cam": np.zeros((0, 4, 4))}
    w = DatasetWriter(path, {"scenes": 1, "problems": P, "views": 0},
                      {"K": 1, "C": 0, "G": 1, "M": 4, "H": 16, "W": 16},
                      {"schema": "seeder-dataset", "version": 1, "seed": 0, "config": {"note": "test store"}})
    w.append({k: np.asarray(v, dtype=ARRAYS[k].dtype) for k, v in blocks.items()})
    w.close()
    return path


def test_each_entry_runs_into_the_folder_as_run_would(store, tmp_path):
    runs = tmp_path / "runs.yaml"
    runs.write_text("- {planner: linear, args: {ik_starts: 8}}\n"
                    "- {planner: linear, args: {ik_starts: 8, n_waypoints: 16}, name: short line}\n")
    where = ["--dataset", store, "--observation", "mesh", "--out", str(tmp_path / "o")]
    first = CLI.invoke(app, ["run", "--planner", "linear", "--planner-arg", "ik_starts=8", *where])
    assert first.exit_code == 0, first.output
    r = CLI.invoke(app, ["run-all", "--runs", str(runs), *where])
    assert r.exit_code == 0, r.output
    # the first entry is the configuration `run` ran (resumed), the second a new one
    lines = [ln for ln in r.output.splitlines() if ln.startswith(("linear", "short line"))]
    assert len(lines) == 2 and "2 of them from an earlier run" in lines[0] and "earlier" not in lines[1], r.output
    conn = sqlite3.connect(tmp_path / "o" / DB_NAME)
    experiments = conn.execute("SELECT name FROM experiments").fetchall()
    planners = dict(conn.execute("SELECT name, id FROM plannerConfigs"))
    per_planner = dict(conn.execute("SELECT plannerid, COUNT(*) FROM runs GROUP BY plannerid"))
    conn.close()
    # one problem set; the name `run --planner linear --planner-arg ik_starts=8` gives, and the entry's own
    assert experiments == [("ds.zarr test [mesh]",)]
    assert sorted(planners) == ["linear(ik_starts=8)", "short line"]
    assert sorted(per_planner.values()) == [2, 2]


def test_entries_taking_a_checkpoint_are_skipped_without_one(store, tmp_path):
    runs = tmp_path / "runs.yaml"
    runs.write_text("- {planner: diffusion, checkpoint: true, args: {iters: 25}}\n"
                    "- {planner: diffusion-only, checkpoint: true}\n")
    args = ["run-all", "--runs", str(runs), "--dataset", store, "--out", str(tmp_path / "o")]
    missing = str(tmp_path / "missing.pt")
    r = CLI.invoke(app, [*args, "--checkpoint", missing])
    assert r.exit_code == 0, r.output
    assert r.output.splitlines() == [f"skipping diffusion(iters=25): no checkpoint at {missing}",
                                     f"skipping diffusion-only: no checkpoint at {missing}"]
    r = CLI.invoke(app, args)
    assert r.exit_code == 0 and "skipping diffusion(iters=25): no --checkpoint given" in r.output
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("text, message", [
    ("- {planner: linear\n", "is not valid YAML at line 2"),
    ("planner: linear\n", "expected a non-empty YAML list"),
    ("[]\n", "expected a non-empty YAML list"),
    ("- {planner: linear}\n- {planner: linear, arg: {ik_starts: 8}}\n", "entry 2: expected keys planner"),
    ("- {planner: linear, args: [ik_starts=8]}\n", "entry 1: expected keys planner"),
    ("- {planner: linear, checkpoint: yes please}\n", "entry 1: expected keys planner"),
    ("- {planner: linear}\n- {planner: nope}\n", "entry 2: unknown planner 'nope'"),
    ("- {planner: linear, args: {1: 2}}\n", "entry 1: planner argument '1=2'"),
    ("- {planner: linear, args: {n_waypoint: 16}}\n", "entry 1: planner 'linear' takes no argument 'n_waypoint'; "
                                                     "its arguments: n_waypoints, ik_starts"),
    ("- {planner: linear, checkpoint: true}\n", "entry 1: planner 'linear' takes no argument 'checkpoint'"),
    ("- {planner: linear, name: [a]}\n", "entry 1: expected keys planner"),
])
def test_a_bad_runs_file_is_one_line_and_nonzero_before_anything_runs(store, tmp_path, text, message):
    runs = tmp_path / "runs.yaml"
    runs.write_text(text)
    r = CLI.invoke(app, ["run-all", "--runs", str(runs), "--dataset", store, "--out", str(tmp_path / "o")])
    assert r.exit_code != 0 and len(r.output.strip().splitlines()) == 1, r.output
    assert r.output.startswith("error: ") and message in r.output, r.output
    assert not (tmp_path / "o").exists()


def test_a_missing_runs_file_is_one_line_and_nonzero(tmp_path):
    r = CLI.invoke(app, ["run-all", "--runs", str(tmp_path / "none.yaml"), "--dataset", "x", "--out", str(tmp_path)])
    assert r.exit_code != 0 and r.output.strip() == f"error: no runs file at {tmp_path / 'none.yaml'}"
