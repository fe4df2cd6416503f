"""The staged pipeline: config parsing, batch files, skipping and recomputing, the CLI's errors, and
(with the real stages, tiny settings) reproducibility across kills, resumes and worker counts."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from datagen.store.dataset import ARRAYS, MEASURED
from pipelines import batches, encoding, stages
from pipelines.cli import app
from pipelines.config import ConfigError, RunConfig, from_dict, load_config, override, stage_fingerprint
from pipelines.execution import run_stage
from pipelines.executor import Executor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
runner = CliRunner()


# ------------------------------------------------------------------------------------- config
def test_config_defaults_and_overrides(tmp_path):
    cfg = load_config(_yaml(tmp_path, "seed: 3\nscenes: {count: 5, kinds: [cubby, dresser]}\n"
                                      "render: {tol: 1}\n"))
    assert cfg.seed == 3 and cfg.scenes.count == 5 and cfg.scenes.kinds == ("cubby", "dresser")
    assert cfg.render.tol == 1.0 and cfg.problems.n == 5
    cfg2 = override(cfg, **{"scenes.count": 9, "seed": None, "scenes.kinds": "tabletop"})
    assert cfg2.scenes.count == 9 and cfg2.seed == 3 and cfg2.scenes.kinds == ("tabletop",)
    assert RunConfig(out="x/d.zarr").work_dir == "x/d.work"


@pytest.mark.parametrize("text, message", [
    ("scenes: {cont: 4}\n", "unknown key scenes.cont (known: count, kinds, batch_size)"),
    ("sede: 1\n", "unknown key sede"),
    ("scenes: {count: four}\n", "scenes.count must be an integer, got 'four'"),
    ("scenes: {count: 0}\n", "scenes.count must be >= 1, got 0"),
    ("scenes: {kinds: [cubby, attic]}\n", "unknown scene kind(s) attic"),
    ("problems: {n: -1}\n", "problems.n must be >= 1"),
    ("solve: {expert: {atempts: 2}}\n", "unknown key solve.expert.atempts"),
    ("scenes: [1, 2\n", "is not valid YAML at line"),
    ("- 1\n", "a config must be a mapping"),
    ("scheduler: udp://x\n", "scheduler must be tcp://host:port or inline"),
])
def test_config_errors_are_one_line(tmp_path, text, message):
    with pytest.raises(ConfigError) as e:
        load_config(_yaml(tmp_path, text))
    assert message in str(e.value) and "\n" not in str(e.value)


def test_fingerprint_follows_the_settings_a_stage_reads():
    a = RunConfig()
    b = override(a, **{"render.resolution": 128, "scenes.count": 99, "workers": 1})
    assert stage_fingerprint(a, "solve") == stage_fingerprint(b, "solve")  # render/count/workers: not solve's
    assert stage_fingerprint(a, "render") != stage_fingerprint(b, "render")
    assert stage_fingerprint(a, "scenes") != stage_fingerprint(override(a, seed=1), "scenes")


def test_fingerprints_cover_the_code(tmp_path, monkeypatch):
    import pipelines.config as config

    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "b.json").write_text("{}")
    before = config.source_hash([str(pkg)])
    assert config.source_hash([str(pkg)]) == before
    (pkg / "sub" / "b.json").write_text("{\"r\": 1}")  # a data file counts too
    assert config.source_hash([str(pkg)]) != before
    cfg = RunConfig()
    fp = stage_fingerprint(cfg, "scenes")
    monkeypatch.setattr(config, "code_hash", lambda: "other code")
    assert stage_fingerprint(cfg, "scenes") != fp


def test_stage_code_is_what_the_stages_import():
    """The stages and everything they import lazily load no pipelines module outside STAGE_CODE, so an
    edit to the others (pack, CLI, executor) may keep a work folder without reusing stale outputs."""
    import subprocess
    import sys

    from pipelines.config import STAGE_CODE

    code = ("import sys, pipelines.stages, datagen.scenes, datagen.scenes.problems, datagen.planning.expert, "
            "datagen.collision.groundtruth, render.scene_views; "
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('pipelines.'))))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    hashed = {e.removesuffix(".py").replace("/", ".") for e in STAGE_CODE if e.startswith("pipelines/")}
    assert "pipelines.stages" in loaded and set(loaded) <= hashed, set(loaded) - hashed


# -------------------------------------------------------------------------------- batch files
def test_batch_file_detects_truncation_and_corruption(tmp_path):
    path = str(tmp_path / "s" / "batch_00000.npz")
    arrays = {"a": np.arange(1000.0), "b": np.array(["x", "yz"])}
    batches.write_batch(path, arrays, "fp")
    got = batches.read_batch(path, "fp")
    assert got.keys() == arrays.keys() and np.array_equal(got["a"], arrays["a"])
    assert os.listdir(tmp_path / "s") == ["batch_00000.npz"]  # no temporary left behind
    with pytest.raises(batches.BatchInvalid, match="made with other code or settings"):
        batches.read_batch(path, "other")
    data = open(path, "rb").read()
    with open(path, "wb") as fh:  # one byte flipped inside an array: the zip CRC notices
        fh.write(data.replace(np.float64(500).tobytes(), np.float64(-1).tobytes()))
    with pytest.raises(batches.BatchInvalid, match="unreadable.*CRC"):
        batches.read_batch(path, "fp")
    members = {**arrays, "a": arrays["a"] + 1}  # a well-formed file whose arrays are not the ones hashed
    np.savez(path, **members, __checksum__=np.array(batches._checksum(arrays)), __fingerprint__=np.array("fp"))
    with pytest.raises(batches.BatchInvalid, match="checksum mismatch"):
        batches.read_batch(path, "fp")
    with open(path, "wb") as fh:
        fh.write(data[: len(data) // 2])
    with pytest.raises(batches.BatchInvalid, match="unreadable"):
        batches.read_batch(path, "fp")


def test_reading_some_arrays_of_a_batch_checks_its_fingerprint_and_names(tmp_path):
    cfg = from_dict({"work": str(tmp_path), "scenes": {"count": 1}})
    path = batches.batch_path(cfg.work_dir, "solve", 0)
    arrays = {"a": np.arange(10.0), "big": np.zeros((4, 256, 256), np.uint16)}
    batches.write_batch(path, arrays, batches.batch_fingerprint(cfg, "solve", 0), cpu_seconds=1.5)
    got = batches.load(cfg, "solve", 0, ("a",))
    assert sorted(got) == ["__cpu_seconds__", "a"] and float(got["__cpu_seconds__"]) == 1.5
    assert np.array_equal(got["a"], arrays["a"])
    with pytest.raises(batches.BatchInvalid, match=f"{path}: unreadable.*rerun the solve stage"):
        batches.load(cfg, "solve", 0, ("nope",))
    with pytest.raises(batches.BatchInvalid, match="made with other code or settings; rerun the solve stage"):
        batches.load(override(cfg, **{"solve.use_graph": False}), "solve", 0, ("a",))
    with pytest.raises(FileNotFoundError, match="missing: run the render stage first"):
        batches.load(cfg, "render", 0, ("a",))


def test_stage_skips_done_batches_and_recomputes_corrupt_ones(tmp_path, monkeypatch):
    calls = []

    def stand_in(cfg, b):  # a stage function of the right form: pure in (cfg, b)
        calls.append(b)
        return {"x": np.full(3, b + 10 * cfg.seed)}

    monkeypatch.setitem(stages.STAGE_FUNCTIONS, "scenes", stand_in)
    cfg = from_dict({"work": str(tmp_path / "w"), "scenes": {"count": 5, "batch_size": 2}})
    with Executor(1, "inline") as ex:
        rep = run_stage(ex, cfg, "scenes")
        assert calls == [0, 1, 2] and rep.skipped == 0
        assert run_stage(ex, cfg, "scenes").skipped == 3 and calls == [0, 1, 2]  # a rerun is a no-op
        with open(batches.batch_path(cfg.work_dir, "scenes", 1), "r+b") as fh:
            fh.truncate(100)
        rep = run_stage(ex, cfg, "scenes")
        assert calls == [0, 1, 2, 1] and rep.recomputed == ["batch 1: unreadable (BadZipFile: File is not a zip file)"]
        rep = run_stage(ex, override(cfg, seed=1), "scenes")  # other settings: all stale
        assert len(rep.recomputed) == 3 and all("other code or settings" in r for r in rep.recomputed)


def test_seeds_depend_on_stage_and_key_only():
    cfg = RunConfig(seed=4)
    a = batches.stage_rng(cfg, "solve", 3, 1).random()
    assert a == batches.stage_rng(override(cfg, workers=1, **{"scenes.batch_size": 7}), "solve", 3, 1).random()
    assert a != batches.stage_rng(cfg, "solve", 3, 2).random() != batches.stage_rng(cfg, "render", 3, 1).random()


# ----------------------------------------------------------------------------------- CLI errors
def test_cli_bad_input_is_one_line_and_nonzero(tmp_path):
    cases = [
        (["run", "--config", _yaml(tmp_path, "scenes: {cont: 1}\n")], "error: unknown key scenes.cont"),
        (["run", "--config", str(tmp_path / "nope.yaml")], "error: config file not found"),
        (["run", "--scenes", "0", "--out", str(tmp_path / "d.zarr")], "error: scenes.count must be >= 1"),
        (["scenes", "--count", "2", "--kinds", "cubby,attic", "--out", str(tmp_path / "w")],
         "error: unknown scene kind(s) attic"),
        (["validate", str(tmp_path / "missing.zarr")], "error: no dataset at"),
        (["solve", "--work", str(tmp_path / "w")], "is not a work folder (no config.yaml)"),
        (["info", str(tmp_path)], "error:"),
    ]
    (tmp_path / "file").write_text("")
    cases.append((["run", "--out", str(tmp_path / "file" / "d.zarr")], "cannot be made: "))
    os.makedirs(tmp_path / "exists.zarr")
    cases.append((["run", "--out", str(tmp_path / "exists.zarr")], "exists; pass --overwrite"))
    for args, message in cases:
        res = runner.invoke(app, args)
        assert res.exit_code == 1, (args, res.output)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, res.stderr)
    assert os.listdir(tmp_path / "exists.zarr") == []  # never touched without --overwrite
    assert not any((tmp_path / n).exists() for n in ("w", "d.zarr", "d.work"))  # bad input writes nothing


def _yaml(tmp_path, text):
    path = tmp_path / f"cfg{abs(hash(text))}.yaml"
    path.write_text(text)
    return str(path)


# ------------------------------------------------------------------------- native crashes
def test_a_solver_crash_costs_one_problem_not_the_batch(tmp_path, monkeypatch):
    def stand_in(cfg, scene, problem, k, checker):  # a solver killed by a signal on the scene's 2nd problem
        if k == 1:  # SIGKILL, not SIGSEGV: same death for the parent, without faulthandler's dump in the log
            os.kill(os.getpid(), signal.SIGKILL)
        return {"solved": False, "reason": f"stand-in {k}", "solve_time": 0.0}

    cfg = from_dict({"work": str(tmp_path), "scenes": {"count": 1}})
    P = 4
    batches.write_batch(batches.batch_path(cfg.work_dir, "scenes", 0),
                        {**encoding.scenes_to_batch([_box_scene()]), "index": np.array([0], np.int32)},
                        batches.batch_fingerprint(cfg, "scenes", 0))
    z = np.zeros((P, 7))
    batches.write_batch(batches.batch_path(cfg.work_dir, "problems", 0),
                        {"scene": np.zeros(P, np.int32), "start_q": z, "goal_pose": z, "goal_q": z,
                         "goal_ik": z[:, None], "n_goal_ik": np.ones(P, np.int32), "origin": np.zeros(P, np.int8)},
                        batches.batch_fingerprint(cfg, "problems", 0))
    monkeypatch.setattr(stages, "_solve_one", stand_in)
    monkeypatch.setattr(stages, "SOLVER_START_METHOD", "fork")  # the child must see the stand-in
    out = stages.solve_stage(cfg, 0)
    assert out["reason"].tolist() == ["stand-in 0", "crash", "stand-in 2", "stand-in 3"]
    assert not out["solved"].any()


MAIN_SCRIPT = """\
import multiprocessing, os, sys, time
with open(sys.argv[1], "a") as f:  # every run of this script, as __main__ or as a child's __mp_main__
    f.write(f"{os.getpid()}\\n")
if __name__ == "__main__":
    from pipelines import stages
    child = multiprocessing.get_context("forkserver").Process(target=time.sleep, args=(0,))
    if sys.argv[2] == "hidden":
        with stages._main_hidden():
            child.start()
    else:
        child.start()
    child.join()
    assert child.exitcode == 0
"""


@pytest.mark.parametrize("how, runs", [("plain", 2), ("hidden", 1)])
def test_a_solver_child_does_not_rerun_the_parents_main_script(tmp_path, how, runs):
    """A forkserver child re-runs its parent's main script (for seeder-data: the CLI's imports, ~2 core-s
    a batch) unless the child starts under ``_main_hidden``; "plain" shows the test can fail."""
    script, marker = tmp_path / "main.py", tmp_path / "runs.txt"
    script.write_text(MAIN_SCRIPT)
    subprocess.run([sys.executable, str(script), str(marker), how], check=True, timeout=120)
    assert len(marker.read_text().split()) == runs


def test_main_hidden_puts_the_main_modules_names_back():
    main = sys.modules["__main__"]
    before = (main.__dict__.get("__file__"), main.__dict__.get("__spec__"))
    with stages._main_hidden():
        assert getattr(main, "__file__", None) is None and main.__spec__ is None
    assert (main.__dict__.get("__file__"), main.__dict__.get("__spec__")) == before


def _box_scene():
    from datagen.world.scene import Cuboid, Scene

    return Scene.from_primitives("cubby", [Cuboid(np.array([0.6, 0, 0.2]), np.array([0.1, 0.1, 0.1]))])


# -------------------------------------------------------------- the real stages, tiny settings
TINY = """\
scenes: {count: 2, batch_size: 1, kinds: [cubby, tabletop]}
problems: {n: 1}
solve: {use_graph: false, isolate: false, expert: {attempts: 1, n_seeds: 4, optimizer: {iterations: 15}}}
render: {resolution: 24}
"""  # isolation (a child per solve batch) has its own test below: here it would only add start-up time
CLI = os.path.join(os.path.dirname(sys.executable), "seeder-data")


def _run(tmp, name, *extra):
    out = str(tmp / f"{name}.zarr")
    res = subprocess.run([CLI, "run", "--config", str(tmp / "tiny.yaml"), "--out", out, "--quiet", *extra],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    return out, res.stdout


def assert_same_dataset(a, b):
    za, zb = zarr.open_group(a, mode="r"), zarr.open_group(b, mode="r")
    cost = ("cost",)  # a measurement, as solve_time is
    assert {k: v for k, v in za.attrs.items() if k not in cost} == {k: v for k, v in zb.attrs.items() if k not in cost}
    for name in ARRAYS:
        if name not in MEASURED:
            np.testing.assert_array_equal(za[name][...], zb[name][...], err_msg=name)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run on a local dask cluster of two workers."""
    tmp = tmp_path_factory.mktemp("ref")
    (tmp / "tiny.yaml").write_text(TINY)
    out, stdout = _run(tmp, "ref", "--workers", "2")
    assert "made 2 scenes" in stdout
    return out


def test_dataset_validates(reference):
    res = runner.invoke(app, ["validate", reference, "--full"])
    assert res.exit_code == 0 and res.stdout.startswith("valid: 2 scenes"), res.output


def test_killed_one_worker_run_resumes_to_the_two_worker_dataset_and_corrupt_batches_are_redone(
        reference, tmp_path):
    (tmp_path / "tiny.yaml").write_text(TINY)
    out = str(tmp_path / "k.zarr")
    work = tmp_path / "k.work"
    proc = subprocess.Popen([CLI, "run", "--config", str(tmp_path / "tiny.yaml"), "--out", out, "--quiet",
                             "--workers", "1"], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (work / "solve" / "batch_00000.npz").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the run, its dask workers and solver children, mid-way
    assert proc.wait() == -signal.SIGKILL and not os.path.exists(out)
    assert not (work / "render").exists()
    _run(tmp_path, "k", "--workers", "1")
    assert_same_dataset(reference, out)  # nothing lost or duplicated; 1 worker == 2 workers
    # a truncated batch is found, recomputed, reported; the dataset comes out the same
    with open(work / "solve" / "batch_00001.npz", "r+b") as fh:
        fh.truncate(64)
    _, stdout = _run(tmp_path, "k", "--scheduler", "inline", "--overwrite")
    assert "recomputed solve batch 1: unreadable" in stdout
    assert_same_dataset(reference, out)
    assert "solve batch 1: unreadable" in (work / "pipeline.log").read_text()


def test_info_stats_and_show(reference, tmp_path):
    import json

    res = runner.invoke(app, ["info", reference, "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    ds = zarr.open_group(reference, mode="r")
    assert info["problems"] == ds["problems/scene"].shape[0] == ds.attrs["counts"]["problems"]
    assert sum(sum(row.values()) for row in info["problems_per_kind_split"].values()) == info["problems"]
    assert info["bytes_per_problem"] > 0
    work = reference.replace(".zarr", ".work")
    res = runner.invoke(app, ["stats", work, "--json"])
    assert res.exit_code == 0, res.output
    table = json.loads(res.stdout)
    assert table["all"]["scenes"] == 2 and set(table) == {"cubby", "tabletop", "all"}
    res = runner.invoke(app, ["show", work, "--problem", "0", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    pngs = sorted(os.listdir(tmp_path))
    stem = os.path.basename(work).removesuffix(".work")  # named after the store: several can share a folder
    assert pngs[0] == f"{stem}_problem_0_scene.png"
    assert all(open(tmp_path / p, "rb").read(4) == b"\x89PNG" for p in pngs)
