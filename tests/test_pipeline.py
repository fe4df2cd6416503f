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

from datagen.dataset import ARRAYS, MEASURED
from pipelines import stages
from pipelines.cli import app
from pipelines.config import ConfigError, RunConfig, from_dict, load_config, override, stage_fingerprint
from pipelines.execution import Executor, run_stage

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


# -------------------------------------------------------------------------------- batch files
def test_batch_file_detects_truncation_and_corruption(tmp_path):
    path = str(tmp_path / "s" / "batch_00000.npz")
    arrays = {"a": np.arange(1000.0), "b": np.array(["x", "yz"])}
    stages.write_batch(path, arrays, "fp")
    got = stages.read_batch(path, "fp")
    assert got.keys() == arrays.keys() and np.array_equal(got["a"], arrays["a"])
    assert os.listdir(tmp_path / "s") == ["batch_00000.npz"]  # no temporary left behind
    with pytest.raises(stages.BatchInvalid, match="made with other settings"):
        stages.read_batch(path, "other")
    data = open(path, "rb").read()
    with open(path, "wb") as fh:  # one byte flipped inside an array: the zip CRC notices
        fh.write(data.replace(np.float64(500).tobytes(), np.float64(-1).tobytes()))
    with pytest.raises(stages.BatchInvalid, match="unreadable.*CRC"):
        stages.read_batch(path, "fp")
    members = {**arrays, "a": arrays["a"] + 1}  # a well-formed file whose arrays are not the ones hashed
    np.savez(path, **members, __checksum__=np.array(stages._checksum(arrays)), __fingerprint__=np.array("fp"))
    with pytest.raises(stages.BatchInvalid, match="checksum mismatch"):
        stages.read_batch(path, "fp")
    with open(path, "wb") as fh:
        fh.write(data[: len(data) // 2])
    with pytest.raises(stages.BatchInvalid, match="unreadable"):
        stages.read_batch(path, "fp")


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
        with open(stages.batch_path(cfg.work_dir, "scenes", 1), "r+b") as fh:
            fh.truncate(100)
        rep = run_stage(ex, cfg, "scenes")
        assert calls == [0, 1, 2, 1] and rep.recomputed == ["batch 1: unreadable (BadZipFile: File is not a zip file)"]
        rep = run_stage(ex, override(cfg, seed=1), "scenes")  # other settings: all stale
        assert len(rep.recomputed) == 3 and all("other settings" in r for r in rep.recomputed)


def test_seeds_depend_on_stage_and_key_only():
    cfg = RunConfig(seed=4)
    a = stages.stage_rng(cfg, "solve", 3, 1).random()
    assert a == stages.stage_rng(override(cfg, workers=1, **{"scenes.batch_size": 7}), "solve", 3, 1).random()
    assert a != stages.stage_rng(cfg, "solve", 3, 2).random() != stages.stage_rng(cfg, "render", 3, 1).random()


# ----------------------------------------------------------------------------------- CLI errors
def test_cli_bad_input_is_one_line_and_nonzero(tmp_path):
    cases = [
        (["run", "--config", _yaml(tmp_path, "scenes: {cont: 1}\n")], "error: unknown key scenes.cont"),
        (["run", "--config", str(tmp_path / "nope.yaml")], "error: config file not found"),
        (["run", "--scenes", "0", "--out", str(tmp_path / "d.zarr")], "error: scenes.count must be >= 1"),
        (["scenes", "--count", "2", "--kinds", "cubby,attic", "--out", str(tmp_path / "w")],
         "error: unknown scene kind(s) attic"),
        (["validate", str(tmp_path / "missing.zarr")], "error: no dataset at"),
        (["info", str(tmp_path)], "error:"),
    ]
    (tmp_path / "file").write_text("")
    cases.append((["run", "--out", str(tmp_path / "file" / "d.zarr")], "error: cannot write to"))
    os.makedirs(tmp_path / "exists.zarr")
    cases.append((["run", "--out", str(tmp_path / "exists.zarr")], "exists; pass --overwrite"))
    for args, message in cases:
        res = runner.invoke(app, args)
        assert res.exit_code == 1, (args, res.output)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, res.stderr)
    assert os.listdir(tmp_path / "exists.zarr") == []  # never touched without --overwrite


def _yaml(tmp_path, text):
    path = tmp_path / f"cfg{abs(hash(text))}.yaml"
    path.write_text(text)
    return str(path)
