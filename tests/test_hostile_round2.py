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
