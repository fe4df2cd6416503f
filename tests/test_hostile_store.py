"""Stores a user points us at: ``--overwrite`` replaces only a seeder store (atomically), and a store with
out-of-range indices is reported by the validator and refused, in one line, by every reader."""

import os

import numpy as np
import pytest
import zarr
from test_dataset import make_columns, write
from typer.testing import CliRunner

from datagen.store import dataset as dataset_module
from datagen.store.dataset import DatasetError, check_target, open_dataset, validate_structure
from pipelines.cli import app

runner = CliRunner()
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MPINETS = os.path.join(ROOT, "tests", "data", "mpinets_sample.hdf5")


def _one_line_error(args, message):
    res = runner.invoke(app, args)
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error:"), (args, res.output)
    assert message in lines[0], (args, lines[0])


def _user_folder(path):
    os.makedirs(path / "notes")
    (path / "thesis.tex").write_text("years of work")
    (path / "notes" / "a.txt").write_text("a")
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


# ------------------------------------------------------------------------------------ --overwrite
def test_overwrite_refuses_a_folder_that_is_not_a_store_and_leaves_it_intact(tmp_path):
    target = tmp_path / "mine"
    before = _user_folder(target)
    for args in (["run", "--scenes", "1", "--out", str(target), "--overwrite", "--quiet"],
                 ["import", "mpinets", MPINETS, "--out", str(target), "--overwrite"]):
        _one_line_error(args, "is not a seeder dataset store")
    zarr.open_group(str(tmp_path / "other.zarr"), mode="w").attrs["schema"] = "someone-elses"
    cols, _ = make_columns(np.random.default_rng(0))
    for path in (target, tmp_path / "other.zarr"):  # the writer itself (pack, import) refuses too
        with pytest.raises(FileExistsError, match="not a seeder dataset store"):
            write(path, cols, overwrite=True)
    assert sorted(str(p.relative_to(target)) for p in target.rglob("*")) == before
    assert (target / "thesis.tex").read_text() == "years of work"
    assert zarr.open_group(str(tmp_path / "other.zarr"), mode="r").attrs["schema"] == "someone-elses"


def test_overwrite_never_replaces_the_working_folder_or_its_parents(tmp_path, monkeypatch):
    cols, _ = make_columns(np.random.default_rng(0))
    write(tmp_path / "d.zarr", cols)
    monkeypatch.chdir(tmp_path / "d.zarr")  # even when the working folder is itself a seeder store
    for out in (".", ".."):  # inside tmp_path: safe to hand to code that might (wrongly) delete them
        _one_line_error(["run", "--scenes", "1", "--out", out, "--overwrite", "--quiet"], "never replaces it")
        with pytest.raises(FileExistsError, match="never replaces it"):
            write(out, cols, overwrite=True)
    for out in (".", "..", os.sep, os.path.expanduser("~")):  # the check alone, which deletes nothing
        with pytest.raises(FileExistsError, match="never replaces it"):
            check_target(out, overwrite=True)
    assert validate_structure(open_dataset(str(tmp_path / "d.zarr"))) == []


def test_overwrite_replaces_a_store_and_a_kill_midway_keeps_the_old_one(tmp_path, monkeypatch):
    path = tmp_path / "d.zarr"
    old, _ = make_columns(np.random.default_rng(0))
    new, _ = make_columns(np.random.default_rng(1))
    write(path, old)
    write(path, new, overwrite=True)
    np.testing.assert_array_equal(open_dataset(str(path))["problems/dt"][...], new["problems/dt"])
    assert sorted(os.listdir(tmp_path)) == ["d.zarr"]  # no temporary or set-aside store left

    real_replace = os.replace

    def killed_before_the_new_store_moves_in(src, dst):  # zarr's own file writes pass through
        if os.path.abspath(dst) == str(path) and ".tmp-" in str(src):
            raise KeyboardInterrupt
        real_replace(src, dst)

    monkeypatch.setattr(dataset_module.os, "replace", killed_before_the_new_store_moves_in)
    with pytest.raises(KeyboardInterrupt):
        write(path, old, overwrite=True)
    monkeypatch.undo()
    kept = [tmp_path / n for n in os.listdir(tmp_path) if ".tmp-" not in n]
    assert len(kept) == 1  # the store of before, at its path or set aside: never deleted first
    np.testing.assert_array_equal(open_dataset(str(kept[0]))["problems/dt"][...], new["problems/dt"])


# ------------------------------------------------------------------------------ broken indices
@pytest.mark.parametrize("name, row, value, message", [
    ("problems/views", (3, 0), 999, "problems/views: 1 values outside the views [-1, 12) (row 3: 999)"),
    ("problems/scene", -1, 500, "problems/scene: 1 values outside the scenes [0, 6) (row 17: 500)"),
    ("views/scene", 0, -4, "views/scene: 1 values outside the scenes [0, 6) (row 0: -4)"),
    ("scenes/kind", 2, 77, "scenes/kind: 1 values outside the codes [0, 5) (row 2: 77)"),
])
def test_out_of_range_indices_are_reported_and_refused(tmp_path, name, row, value, message):
    cols, _ = make_columns(np.random.default_rng(1))
    cols[name] = cols[name].copy()
    cols[name][row] = value
    path = str(tmp_path / "bad.zarr")
    write(path, cols)
    assert message in validate_structure(open_dataset(path, check=False))
    with pytest.raises(DatasetError, match="is broken: " + message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[")):
        open_dataset(path)
    _one_line_error(["info", path], message)
    res = runner.invoke(app, ["validate", path])
    assert res.exit_code == 1 and message in res.stderr and "Traceback" not in res.output, res.output
