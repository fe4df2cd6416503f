"""Hostile inputs, the low items of issue #16: nothing a user gives the tools games the timing, exits the
command silently, exposes a run to the network, or replaces a file that is not ours."""

import logging
import subprocess
import sys

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from benchmark.protocol import Plan, PlanError, as_plan


# ------------------------------------------------------------------ a planner's phase times and values
@pytest.mark.parametrize("phases, wall, where", [
    ({"perception": 5.0}, 1.0, "sum to 5"),  # longer than the call: plan time would read 0
    ({"perception": 0.6, "ik": 0.6}, 1.0, "sum to 1.2"),
    ({"perception": -1.0}, 1.0, "'perception'"),
    ({"ik": float("nan")}, 1.0, "'ik'"),
    ({"perception": float("inf")}, float("inf"), "'perception'"),
    ({"perception": 1j}, 1.0, "phase_times"),
])
def test_phase_times_must_fit_in_the_wall_time(phases, wall, where):
    with pytest.raises(PlanError) as e:
        as_plan(Plan(np.zeros((8, 7)), 0.1, phases), wall)
    assert e.value.reason == "wrong_shape" and where in str(e.value)
    assert as_plan(Plan(np.zeros((8, 7)), 0.1, {"perception": 0.4, "ik": 0.6}), 1.0).phase_times["ik"] == 0.6


@pytest.mark.parametrize("out", [(np.zeros((8, 7), complex), 0.1), ([[1j] * 7] * 8, 0.1),
                                 (np.zeros((8, 7)), 0.1 + 0j)])
def test_complex_plans_are_refused(out):
    with pytest.raises(PlanError) as e:
        as_plan(out)
    assert e.value.reason == "wrong_shape" and "complex" in str(e.value)


# ------------------------------------------------------------- a plugin that exits while it is imported
def test_a_plugin_exiting_at_import_is_an_error_not_a_silent_success(tmp_path):
    plugin = tmp_path / "quits.py"
    plugin.write_text("import os\nos._exit(0)\n\ndef make():\n    pass\n")
    # in a child python: were the plugin imported in-process, it would end pytest itself
    res = subprocess.run([sys.executable, "-c", "from benchmark.cli import app; app()", "run", "--planner",
                          f"{plugin}:make", "--dataset", str(tmp_path / "none.zarr"), "--observation", "mesh",
                          "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    lines = (res.stdout + res.stderr).strip().splitlines()
    assert res.returncode == 1 and lines == [f"error: planner '{plugin}:make': loading it ended the process "
                                             "(exit status 0)"], (res.returncode, lines)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------- the dask dashboard of a local run
def test_the_local_dashboard_listens_on_loopback_only():
    from distributed import LocalCluster

    from pipelines.executor import cluster_kwargs

    kw = {**cluster_kwargs(0), "processes": False, "silence_logs": logging.CRITICAL}  # no workers needed
    with LocalCluster(**kw) as cluster:
        bound = [s.getsockname()[0] for s in cluster.scheduler.http_server._sockets.values()]
    assert bound and all(host == "127.0.0.1" for host in bound), bound


# --------------------------------------------------------------- rerunning a finished seeder-data run
TINY_RUN = {"scenes": {"count": 1, "batch_size": 1, "kinds": ["tabletop"]}, "problems": {"n": 1},
            "solve": {"use_graph": False, "isolate": False,
                      "expert": {"attempts": 1, "n_seeds": 4, "optimizer": {"iterations": 15}}},
            "render": {"resolution": 24}, "scheduler": "inline"}


def test_rerunning_a_finished_run_is_a_no_op(tmp_path):
    from pipelines.cli import app

    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY_RUN))
    out, work = tmp_path / "d.zarr", tmp_path / "w"

    def run(*extra):
        res = CliRunner().invoke(app, ["run", "--quiet", "--config", str(config), "--out", str(out),
                                       "--work", str(work), *extra])
        return res.exit_code, res.output.strip().splitlines()

    code, lines = run()
    assert code == 0, lines
    before = (out / "zarr.json").stat().st_mtime_ns
    code, lines = run()
    assert code == 0 and lines == [f"{out} is up to date with these settings; nothing to do "
                                   "(--overwrite rebuilds it)"], lines
    assert (out / "zarr.json").stat().st_mtime_ns == before  # the store is kept as it is
    code, lines = run("--scenes", "2")  # more data than the store holds: not a no-op, and not replaced
    assert code == 1 and lines == [f"error: {out} exists; pass --overwrite to replace it"], lines


# ------------------------------------------------------- export --overwrite and a file that is not ours
@pytest.mark.parametrize("fmt, name, write", [
    ("robometrics", "notes.yaml", lambda p: p.write_text("- a list\n- of my notes\n")),
    ("robometrics", "thesis.tex", lambda p: p.write_text("\\documentclass{article}\n")),
    ("mpinets", "mine.hdf5", lambda p: p.write_bytes(b"\x89HDF not really")),
    ("moveit", "report.txt", lambda p: p.write_text("mine")),
])
def test_export_overwrite_replaces_only_an_export(tmp_path, fmt, name, write):
    from pipelines.cli import app

    target = tmp_path / name
    write(target)
    before = target.read_bytes()
    res = CliRunner().invoke(app, ["export", fmt, str(tmp_path / "none.zarr"), "--out", str(target), "--overwrite"])
    lines = res.output.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith(f"error: {target} is not ")
    assert lines[0].endswith("not replacing it") and target.read_bytes() == before


def test_export_overwrite_accepts_a_previous_export(tmp_path):
    import h5py

    from pipelines.interop import is_export

    (tmp_path / "old.yaml").write_text(yaml.safe_dump({"tabletop_neutral_start": [{"start": [0.0] * 7}]}))
    with h5py.File(tmp_path / "old.hdf5", "w") as f:
        f.create_dataset("scene_type", data=np.array([b"tabletop"]))
        f.create_dataset("problem_type", data=np.array([b"neutral_start"]))
    assert is_export("robometrics", str(tmp_path / "old.yaml")) and is_export("mpinets", str(tmp_path / "old.hdf5"))
    assert not is_export("mpinets", str(tmp_path / "old.yaml")) and not is_export("robometrics", str(tmp_path))
