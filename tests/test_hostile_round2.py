"""Hostile input, round two (issue #29): a report never replaces another run's results, a planner's output
is bounded before the benchmark computes on it, a damaged store or results file is one line naming what is
broken, a memory limit is one the system takes, and a plugin rewriting the dataset is noticed."""

import os
import sqlite3

import numpy as np
import pytest
import test_bench_cli_runs
from test_bench_runner import cases, rows
from test_dataset import make_columns, write
from typer.testing import CliRunner

from benchmark.cli import app
from benchmark.protocol import MAX_WAYPOINTS, Plan, PlanError, as_plan
from benchmark.recording import RunSpec
from benchmark.results import DB_NAME, read_entries
from benchmark.runner import run

CLI = CliRunner()


@pytest.fixture(scope="module")
def bench_store(tmp_path_factory) -> str:
    """test_bench_cli_runs' store: two test-split problems in a tabletop scene, for mesh runs."""
    return test_bench_cli_runs.store.__wrapped__(tmp_path_factory)
PLANNERS = os.path.join(os.path.dirname(__file__), "bench_bad_planners.py")


def one_line(args, message):
    """``seeder-bench args`` fails: exit 1, one ``error:`` line on stderr holding ``message``."""
    res = CLI.invoke(app, args)
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], \
        (args, res.output, res.stderr)
    return lines[0]


def bench_run(bench_store, out, *extra, name=None):
    args = ["run", "--planner", "linear", "--planner-arg", "ik_starts=8", "--dataset", bench_store, "--observation",
            "mesh", "--out", str(out), *(["--name", name] if name else []), *extra]
    res = CLI.invoke(app, args)
    assert res.exit_code == 0, res.output
    return res


# ------------------------------------------------- 1. report --out on another run's results folder
def test_report_never_replaces_another_runs_results_without_overwrite(bench_store, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    bench_run(bench_store, a, name="mine")
    bench_run(bench_store, b, name="theirs")
    before = (b / DB_NAME).read_bytes()
    one_line(["report", str(a), "--out", str(b)], "not a report's")
    assert (b / DB_NAME).read_bytes() == before and sorted(os.listdir(b)) == [DB_NAME]
    # a report folder is told by its database: rewriting it needs --overwrite, as before
    r = tmp_path / "r"
    assert CLI.invoke(app, ["report", str(a), "--out", str(r)]).exit_code == 0
    one_line(["report", str(a), "--out", str(r)], "already holds a report (use --overwrite)")
    os.remove(r / "report.md")  # still a report's database: not taken for a run's
    one_line(["report", str(a), "--out", str(r)], "already holds a report (use --overwrite)")


def test_report_overwrite_keeps_the_replaced_results_until_the_new_database_is_complete(
        bench_store, tmp_path, monkeypatch):
    from benchmark import results

    a, b = tmp_path / "a", tmp_path / "b"
    bench_run(bench_store, a, name="mine")
    bench_run(bench_store, b, name="theirs")
    before = (b / DB_NAME).read_bytes()
    real = results.ResultsDB.merge

    def dies_midway(self, other, tag):
        real(self, other, tag)
        raise KeyboardInterrupt  # killed while building the merged database

    monkeypatch.setattr(results.ResultsDB, "merge", dies_midway)
    CLI.invoke(app, ["report", str(a), "--out", str(b), "--overwrite"])
    assert (b / DB_NAME).read_bytes() == before and sorted(os.listdir(b)) == [DB_NAME]  # no temp file left
    monkeypatch.setattr(results.ResultsDB, "merge", real)
    res = CLI.invoke(app, ["report", str(a), "--out", str(b), "--overwrite"])
    assert res.exit_code == 0, res.output
    assert [e["name"] for e in read_entries(str(b / DB_NAME))] == ["mine"]


def test_a_folder_named_twice_is_reported_once(bench_store, tmp_path):
    from benchmark.report import load_columns

    a = tmp_path / "a"
    bench_run(bench_store, a)
    assert len(load_columns([str(a), str(a), str(a) + "/"])) == 1
    assert CLI.invoke(app, ["report", str(a), str(a), "--out", str(tmp_path / "r")]).exit_code == 0
    assert len(read_entries(str(tmp_path / "r" / DB_NAME))) == 1


@pytest.mark.parametrize("command", ["run", "report", "run-all", "score"])
@pytest.mark.parametrize("out, message", [("", "--out must name a folder, got ''"),
                                          ("/dev/null/x", "/dev/null is not a folder")])
def test_an_unusable_out_is_one_line(bench_store, tmp_path, command, out, message):
    runs = tmp_path / "runs.yaml"
    runs.write_text("- {planner: linear}\n")
    np.savez(tmp_path / "t.npz", problem=np.arange(1), waypoints=np.zeros((1, 32, 7)), dt=np.ones(1))
    rest = {"run": ["--planner", "linear", "--dataset", bench_store], "report": [str(tmp_path)],
            "run-all": ["--runs", str(runs), "--dataset", bench_store],
            "score": ["--trajectories", str(tmp_path / "t.npz"), "--dataset", bench_store]}[command]
    one_line([command, *rest, "--out", out], message)


# ------------------------------------------------------------------ 2. a planner's output size
def test_a_plan_past_the_waypoint_cap_is_too_long_before_any_array_is_made():
    huge = np.broadcast_to(np.zeros(7), (2_000_000, 7))  # no memory behind it: converting it would take 112 MB
    for out in ((huge, 0.1), Plan(huge, 0.1), ([[0.0] * 7] * (MAX_WAYPOINTS + 1), 0.1)):
        with pytest.raises(PlanError) as e:
            as_plan(out)
        assert e.value.reason == "too_long" and f"more than the {MAX_WAYPOINTS}" in str(e.value)
    with pytest.raises(PlanError) as e:
        as_plan((np.broadcast_to(np.zeros(1), (8, 10**9)), 0.1))
    assert e.value.reason == "wrong_shape"
    assert as_plan((np.zeros((MAX_WAYPOINTS, 7)), 0.1)).waypoints.shape == (MAX_WAYPOINTS, 7)


PLUGIN = '''
import numpy as np
import benchmark.runner
from benchmark.protocol import Plan

benchmark.runner.as_plan = lambda out, wall=0.0: out  # the worker's own check, bypassed


class Long:
    def plan(self, query):
        n = {0: 50_000, 1: 400_000}.get(query.problem, 32)  # 2.8 MB through the pipe; 22 MB, past its cap
        return Plan(np.tile(query.start_q, (n, 1)), 0.1)


def make():
    return Long()
'''


def test_the_runner_refuses_long_plans_in_the_worker_and_in_the_parent(tmp_path):
    cs, goals = cases(3)
    run(RunSpec(f"{PLANNERS}:straight", {"goals": goals, "n": 20_000}, observation="mesh"), cs[:1],
        str(tmp_path / "honest"))
    got = rows(str(tmp_path / "honest"))
    assert got[0]["failure"] == "too_long" and "20000 waypoints" in got[0]["failure_detail"]
    plugin = tmp_path / "long.py"
    plugin.write_text(PLUGIN)
    run(RunSpec(f"{plugin}:make", {}, observation="mesh"), cs, str(tmp_path / "bypass"))
    got = {r["problem"]: r for r in rows(str(tmp_path / "bypass"))}
    assert got[0]["failure"] == "too_long" and "50000 waypoints" in got[0]["failure_detail"]
    assert got[1]["failure"] == "too_long" and "worker killed" in got[1]["failure_detail"]
    assert got[2]["failure"] != "too_long" and got[2]["n_waypoints"] == 32  # the replaced worker goes on
    assert all(r["trajectory"] is None for r in (got[0], got[1]))


def test_score_refuses_a_file_past_the_waypoint_cap_from_its_header(bench_store, tmp_path):
    path = tmp_path / "long.npz"
    np.savez(path, problem=np.arange(1), waypoints=np.zeros((1, MAX_WAYPOINTS + 1, 7)), dt=np.ones(1))
    one_line(["score", "--trajectories", str(path), "--dataset", bench_store, "--out", str(tmp_path / "o")],
             f"more than {MAX_WAYPOINTS} waypoints")
    assert not (tmp_path / "o").exists()


def test_score_on_a_npy_or_a_truncated_npz_is_one_line(bench_store, tmp_path):
    np.save(tmp_path / "t.npy", np.zeros((1, 32, 7)))
    np.savez(tmp_path / "t.npz", problem=np.arange(1), waypoints=np.zeros((1, 32, 7)), dt=np.ones(1))
    data = (tmp_path / "t.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    for name, message in (("t.npy", "is a single .npy array"), ("cut.npz", "is not an .npz archive")):
        one_line(["score", "--trajectories", str(tmp_path / name), "--dataset", bench_store, "--out",
                  str(tmp_path / "o")], message)


# ------------------------------------------------------------------------- 6. a damaged depth shard
def test_a_flipped_byte_in_a_depth_shard_is_one_line_naming_array_and_shard(tmp_path):
    from datagen.store.dataset import DatasetError, open_dataset

    path = tmp_path / "d.zarr"
    cols, _ = make_columns(np.random.default_rng(0))
    write(path, cols)
    shard = path / "views" / "depth" / "c" / "1" / "0" / "0"
    data = bytearray(shard.read_bytes())
    data[len(data) // 4] ^= 0x10
    shard.write_bytes(bytes(data))
    where = "views/depth shard 1 (rows 4-7, file views/depth/c/1/0/0)"
    with pytest.raises(DatasetError, match=r"views/depth shard 1 \(rows 4-7"):
        open_dataset(str(path)).view(5)
    line = one_line(["run", "--planner", "linear", "--dataset", str(path), "--split", "all", "--out",
                     str(tmp_path / "o")], where)
    assert "checksum" in line


# ---------------------------------------------------------------------------------- 7. --memory-limit
def test_a_memory_limit_past_what_setrlimit_takes_is_no_limit_and_one_below_a_worker_is_refused(bench_store, tmp_path):  # noqa: E501
    from benchmark.runner import MIN_MEMORY_LIMIT, RunError, worker_memory_limit

    assert worker_memory_limit(1e12 * 2**30) is None and worker_memory_limit(None) is None
    assert worker_memory_limit(2 * 2**30) == 2 * 2**30
    cs, goals = cases(1)
    spec = RunSpec(f"{PLANNERS}:straight", {"goals": goals}, observation="mesh")
    s = run(spec, cs, str(tmp_path / "huge"), memory_limit=1e12 * 2**30)
    assert s.done == 1 and s.failures.get("crash") is None
    with pytest.raises(RunError, match="below the 0.5 GiB a worker needs"):
        run(spec, cs, str(tmp_path / "tiny"), memory_limit=MIN_MEMORY_LIMIT / 2)
    assert not (tmp_path / "tiny").exists()
    one_line(["run", "--planner", "linear", "--dataset", bench_store, "--observation", "mesh", "--out",
              str(tmp_path / "o"), "--memory-limit", "0.001"], "--memory-limit must be a finite number >= 0.5")
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------- 8. a results file that is not one
@pytest.mark.parametrize("command", ["run", "score", "report"])
def test_a_results_file_of_random_bytes_is_one_line_and_left_as_it_is(bench_store, tmp_path, command):
    out = tmp_path / "o"
    out.mkdir()
    junk = np.random.default_rng(0).bytes(5000)
    (out / DB_NAME).write_bytes(junk)
    np.savez(tmp_path / "t.npz", problem=np.arange(1), waypoints=np.zeros((1, 32, 7)), dt=np.ones(1))
    args = {"run": ["run", "--planner", "linear", "--dataset", bench_store, "--observation", "mesh", "--out", str(out)],
            "score": ["score", "--trajectories", str(tmp_path / "t.npz"), "--dataset", bench_store, "--out", str(out)],
            "report": ["report", str(out), "--out", str(tmp_path / "r")]}[command]
    one_line(args, f"{out / DB_NAME} is not a results database")
    assert (out / DB_NAME).read_bytes() == junk and sorted(os.listdir(out)) == [DB_NAME]


@pytest.mark.parametrize("command", ["run", "report"])
def test_a_results_file_that_is_a_folder_is_one_line(bench_store, tmp_path, command):
    out = tmp_path / "o"
    (out / DB_NAME).mkdir(parents=True)
    args = {"run": ["run", "--planner", "linear", "--dataset", bench_store, "--observation", "mesh", "--out", str(out)],
            "report": ["report", str(out), "--out", str(tmp_path / "r")]}[command]
    one_line(args, f"{out / DB_NAME} is a folder, not a results database")


def test_a_database_of_another_program_is_one_line(tmp_path):
    from benchmark.results import ResultsError

    conn = sqlite3.connect(tmp_path / DB_NAME)
    conn.execute("CREATE TABLE runs (x)")
    conn.execute("CREATE TABLE experiments (id, setup)")
    conn.execute("INSERT INTO experiments VALUES (1, 'not json')")
    conn.commit()
    conn.close()
    with pytest.raises(ResultsError, match="not a results database"):
        read_entries(str(tmp_path / DB_NAME))


# --------------------------------------------------------------------------- 3. training's memory
def _train_cli(store_path, tmp_path, body):
    from pipelines.cli import app as data_app

    config = tmp_path / "train.yaml"
    config.write_text(body)
    return CliRunner().invoke(data_app, ["train", "--dataset", store_path, "--config", str(config), "--device",
                                         "cpu", "--out", str(tmp_path / "m.pt")])


def test_a_batch_larger_than_the_train_split_is_refused_before_anything_is_allocated(training_store, tmp_path):
    res = _train_cli(training_store, tmp_path, "batch: 100000000\nsteps: 1\n")
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1, res.output
    assert "batch 100000000 is larger than the train split" in lines[0] and "lower batch to at most" in lines[0]
    assert not (tmp_path / "m.pt").exists()


def test_a_step_past_the_available_memory_is_refused_in_one_line(training_store, tmp_path, monkeypatch):
    import pipelines.train

    monkeypatch.setattr(pipelines.train, "available_memory", lambda: (2**20, None))  # a 1 MiB machine
    res = _train_cli(training_store, tmp_path, "batch: 4\nsteps: 1\n")
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and "a training step needs at least" in lines[0], res.output
    assert "more than the 0.0 GiB available: lower batch or shuffle_buffer" in lines[0]
    assert not (tmp_path / "m.pt").exists()


def test_ctrl_c_while_data_loads_stops_at_once(training_store, tmp_path, monkeypatch):
    import signal
    import time

    import torch
    from test_diffusion_pipeline import CFG

    import diffusion.data
    from diffusion.config import TrainConfig
    from pipelines.train import train

    torch.set_num_threads(1)
    def slow(self, samples):  # a batch that takes ten minutes to load, and Ctrl-C while it does
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(600)

    monkeypatch.setattr(diffusion.data.BatchDecoder, "__call__", slow)
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        logs, t0 = [], time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            train(training_store, str(tmp_path / "m.pt"), TrainConfig(**{**CFG.__dict__, "steps": 5}),
                  device="cpu", progress=False, log=logs.append, workers=0)
        assert time.monotonic() - t0 < 30
        assert logs[-1] == "SIGINT while loading data, before the first step: nothing to keep"
        assert not (tmp_path / "m.pt").exists()
    finally:
        signal.signal(signal.SIGINT, inherited)


# ------------------------------------------------------------------------------ 4. seeder-data --out ''
@pytest.mark.parametrize("out, message", [("", "--out must name a dataset store"),
                                          ("/dev/null/d.zarr", "/dev/null is not a folder")])
def test_an_unusable_store_path_is_refused_before_any_work(tmp_path, monkeypatch, out, message):
    import pipelines.execution
    from pipelines.cli import app as data_app

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(pipelines.execution, "run_pipeline", lambda *a, **k: pytest.fail("the pipeline ran"))
    res = CliRunner().invoke(data_app, ["run", "--scenes", "1", "--out", out, "--work", str(tmp_path / "w")])
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and message in lines[0], res.output
    assert os.listdir(tmp_path) == []


# -------------------------------------------------------------- 5. MπNet rows with non-finite geometry
@pytest.mark.parametrize("key, where, value, message", [
    ("cuboid_dims", (1, 0, 0), np.nan, "obstacle 'cuboid_dims' holds nan, not a finite non-negative number"),
    ("cuboid_centers", (1, 0, 2), np.inf, "obstacle 'cuboid_centers' holds inf, not a finite number"),
    ("cylinder_radii", (1, 0, 0), -0.1, "obstacle 'cylinder_radii' holds -0.1"),
    ("global_solutions", (1, 3, 2), np.nan, "'global_solutions' is not finite"),
])
def test_mpinets_rows_with_non_finite_values_are_refused_naming_the_row(tmp_path, key, where, value, message):
    import h5py
    from test_hostile_imports import FIXTURE

    from pipelines.cli import app as data_app

    with h5py.File(FIXTURE) as f, h5py.File(tmp_path / "in.hdf5", "w") as g:
        for k in f:
            x = f[k][()][:3].copy()
            if k == key:
                x[where] = value  # in the second row
            g.create_dataset(k, data=x)
        labels = [f"{a.decode()}_{b.decode()}" for a, b in zip(f["scene_type"][()][:2], f["problem_type"][()][:2])]
    k = labels[:1].count(labels[1])
    res = CliRunner().invoke(data_app, ["import", "mpinets", str(tmp_path / "in.hdf5"), "--out",
                                        str(tmp_path / "o.zarr")])
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1, res.output
    assert f"{labels[1]}[{k}] (row 1): {message}" in lines[0], lines[0]
    assert not (tmp_path / "o.zarr").exists()


# ------------------------------------------------------------------- 9. a plugin rewriting the dataset
REWRITER = '''
import os
import numpy as np


class Rewrites:
    def __init__(self, store):
        self.store = store

    def plan(self, query):
        shard = os.path.join(self.store, "problems", "start_q", "c", "0", "0")
        data = open(shard, "rb").read()
        with open(shard, "wb") as f:  # the same bytes, written again: only the file's time tells
            f.write(data)
        os.utime(shard, ns=(1, 1))
        return np.linspace(query.start_q, query.start_q, 32), 0.1


def make(store):
    return Rewrites(store)
'''


def test_a_dataset_rewritten_during_a_run_is_said_in_the_summary_and_the_session(bench_store, tmp_path):
    import shutil

    store = str(tmp_path / "ds.zarr")
    shutil.copytree(bench_store, store)
    plugin = tmp_path / "rewrites.py"
    plugin.write_text(REWRITER)
    out = tmp_path / "o"
    res = CLI.invoke(app, ["run", "--planner", f"{plugin}:make", "--planner-arg", f"store={store!r}", "--dataset",
                           store, "--observation", "mesh", "--out", str(out)])
    assert res.exit_code == 0, res.output
    warning = [ln for ln in res.stdout.splitlines() if ln.startswith("warning:")]
    assert len(warning) == 1 and "changed during this run (1 file(s) rewritten (first problems/start_q/c/0/0))" \
        in warning[0], res.stdout
    sessions = read_entries(str(out / DB_NAME))[0]["sessions"]
    assert [s["dataset_changed"] for s in sessions] == ["1 file(s) rewritten (first problems/start_q/c/0/0)"]
    bench_run(store, tmp_path / "honest")  # an honest planner: nothing said, nothing recorded
    assert [s["dataset_changed"] for s in read_entries(str(tmp_path / "honest" / DB_NAME))[0]["sessions"]] == [""]


# ----------------------------------------------------------------------------------- low: importers
def test_moveit_refuses_text_and_booleans_as_joint_positions():
    from datagen.interop import FormatError
    from datagen.interop.moveit import parse_request

    names = [f"panda_joint{i}" for i in range(1, 8)]
    goal = [{"joint_constraints": [{"joint_name": n, "position": 0.0} for n in names]}]
    for bad, shown in (("1.0", "'1.0'"), (True, "True")):
        doc = {"start_state": {"joint_state": {"name": names, "position": [0.0, bad, 0, 0, 0, 0, 0]}},
               "goal_constraints": goal}
        with pytest.raises(FormatError, match=f"panda_joint2 position is {shown}, not a number"):
            parse_request(doc, "r.yaml")


def test_moveit_refuses_an_offset_fixed_frame_and_a_set_name_with_a_newline(tmp_path):
    import shutil

    from test_interop_moveit import MBM

    from datagen.interop import FormatError
    from datagen.interop.moveit import parse_scene, read_moveit

    offset = {"fixed_frame_transforms": [{"child_frame_id": "world", "transform": {
        "translation": [0, 0, 0.5], "rotation": [0, 0, 0, 1]}}], "world": {"collision_objects": []}}
    with pytest.raises(FormatError, match="fixed_frame_transforms 'world' is not the identity"):
        parse_scene(offset, "s.yaml")
    bad = tmp_path / "sets" / "cage\npanda"
    shutil.copytree(MBM / "cage_panda", bad)
    with pytest.raises(FormatError, match=r"set name 'cage\\npanda' is empty or holds a control character"):
        read_moveit(str(tmp_path / "sets"))


def test_robometrics_zero_goal_quaternion_says_so_without_a_warning(tmp_path):
    import warnings

    from test_hostile_imports import _doc

    from datagen.interop import FormatError
    from datagen.interop.robometrics import parse_robometrics

    doc = _doc(pose=[0.4, 0.1, 0.5, 0, 0, 0, 0])
    doc = {k: [{**p, "goal_pose": {**p["goal_pose"], "frame": "right_gripper"}} for p in v] for k, v in doc.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning (0 / 0) would fail here
        with pytest.raises(FormatError, match=r"cubby_x\[1\]: goal orientation is a zero quaternion"):
            parse_robometrics(doc, "in.yaml")


# ------------------------------------------------------------------------- low: a training config's keys
@pytest.mark.parametrize("body, key, lines", [("steps: 5\nbatch: 4\nsteps: 7\n", "steps", "1 and 3"),
                                              ("model:\n  patch: 8\n  patch: 4\n", "patch", "2 and 3")])
def test_a_key_given_twice_in_a_training_config_is_refused(tmp_path, body, key, lines):
    res = _train_cli(str(tmp_path / "none.zarr"), tmp_path, body)
    out = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(out) == 1 and f"key {key!r} given twice (lines {lines})" in out[0], res.output


# ---------------------------------------------------------------- low: a killed writer's temporary store
def test_a_killed_writers_temporary_store_is_removed_by_the_next_writer(tmp_path):
    import subprocess
    import sys

    cols, _ = make_columns(np.random.default_rng(0))
    path = tmp_path / "d.zarr"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()  # a pid that has exited
    stale = tmp_path / f"d.zarr.tmp-{dead}"
    (stale / "views").mkdir(parents=True)
    live = tmp_path / f"d.zarr.tmp-{os.getppid()}"  # a running process's: a writer at work, kept
    live.mkdir()
    old = tmp_path / f"d.zarr.old-{dead}"  # may be the only copy of a replaced store: kept
    old.mkdir()
    write(path, cols)
    assert not stale.exists() and live.exists() and old.exists() and path.exists()


# ------------------------------------------------------------- low: a plugin's children end with the run
FORKER = '''
import subprocess
import sys

import numpy as np


class Forks:
    def __init__(self, pidfile):
        self.pidfile = pidfile

    def plan(self, query):
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
        with open(self.pidfile, "a") as f:
            f.write(f"{child.pid} ")
        return np.linspace(query.start_q, query.start_q, 32), 0.1


def make(pidfile):
    return Forks(pidfile)
'''


def test_a_plugins_forked_children_do_not_outlive_the_run(tmp_path):
    import time

    plugin = tmp_path / "forks.py"
    plugin.write_text(FORKER)
    pids = tmp_path / "pids"
    cs, _ = cases(2)
    run(RunSpec(f"{plugin}:make", {"pidfile": str(pids)}, observation="mesh"), cs, str(tmp_path / "o"))
    children = [int(p) for p in pids.read_text().split()]
    assert len(children) == 3  # the warm-up's and two problems'

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        # a zombie (reaped by init later) counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"

    deadline = time.monotonic() + 10
    while any(alive(p) for p in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in children)


# --------------------------------------------------------------------- low: a scheduler that is not there
@pytest.mark.parametrize("address", ["tcp://127.0.0.1:1", "tcp://nohost.invalid:8786"])
def test_a_scheduler_that_cannot_be_reached_is_one_line(tmp_path, monkeypatch, address):
    import pipelines.executor
    from pipelines.cli import app as data_app

    monkeypatch.setattr(pipelines.executor, "SCHEDULER_CONNECT_S", 1)
    res = CliRunner().invoke(data_app, ["run", "--scenes", "1", "--scheduler", address, "--out",
                                        str(tmp_path / "d.zarr"), "--work", str(tmp_path / "w")])
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1, res.output
    assert lines[0].startswith(f"error: cannot reach the dask scheduler {address}"), lines[0]


def test_a_damaged_shard_read_by_a_training_loader_worker_is_one_line_naming_it(training_store, tmp_path):
    import shutil

    from datagen.store.loader import ShardLoader

    store = tmp_path / "ds.zarr"
    shutil.copytree(training_store, store)
    k = ShardLoader(str(store), "train", shuffle_buffer=0).shards[0][0]
    shard = store / "views" / "depth" / "c" / str(k) / "0" / "0"
    data = bytearray(shard.read_bytes())
    data[len(data) // 4] ^= 0x10
    shard.write_bytes(bytes(data))
    # loaded in a DataLoader worker process (the default one), and no val samples read here first
    res = _train_cli(str(store), tmp_path, "batch: 4\nsteps: 1\nval_samples: 0\n")
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1, res.output
    assert f"views/depth shard {k} (" in lines[0] and "does not read" in lines[0], lines[0]


def test_a_store_pickled_to_a_loader_worker_reads_as_before(tmp_path):
    import pickle

    from datagen.store.dataset import open_dataset

    cols, _ = make_columns(np.random.default_rng(0))
    write(tmp_path / "d.zarr", cols)
    ds = pickle.loads(pickle.dumps(open_dataset(str(tmp_path / "d.zarr"))))  # as spawned workers get it
    np.testing.assert_array_equal(ds["views/K"][...], cols["views/K"])
