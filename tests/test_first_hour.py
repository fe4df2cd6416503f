"""What a new user meets first: the README's smallest recipe end to end (dataset → training → a few
benchmark runs → report) at tiny size, and the messages, help texts and pictures around it.

One tiny dataset is built for the module (2 scenes in this process, seed 1 so that one of the two is a
test scene); every test reads it."""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from benchmark.cli import app as bench
from datagen import package_version
from datagen.store.dataset import ARRAYS, open_dataset, scene_split
from datagen.store.splits import SPLITS
from pipelines.cli import app as data

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)
runner = CliRunner()

SEED = 1
TINY = f"""\
seed: {SEED}
scenes: {{count: 2, batch_size: 1, kinds: [cubby, tabletop]}}
problems: {{n: 1}}
solve: {{use_graph: false, isolate: false, expert: {{attempts: 1, n_seeds: 4, optimizer: {{iterations: 15}}}}}}
render: {{resolution: 24}}
"""
TINY_MODEL = """\
model: {image_size: 8, patch: 4, vit_dim: 16, vit_layers: 1, vit_heads: 2, problem_dim: 16,
        unet_channels: [8, 16], step_dim: 16, groups: 4}
batch: 4
warmup: 1
shuffle_buffer: 8
val_every: 2
val_samples: 4
points_per_link: 2
"""
BANNERS = ("pybullet build time", "EGL device choice")


def ok(res):
    assert res.exit_code == 0, res.output
    return res.stdout


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The recipe's first step, ``seeder-data run``, at tiny size (inline: no dask cluster to start):
    the store and what the command printed."""
    assert SPLITS.index("test") in scene_split(SEED, np.arange(2))  # the seed gives the recipe a test scene
    tmp = tmp_path_factory.mktemp("first_hour")
    (tmp / "tiny.yaml").write_text(TINY)
    out = str(tmp / "dataset.zarr")
    stdout = ok(runner.invoke(data, ["run", "--config", str(tmp / "tiny.yaml"), "--out", out, "--scheduler",
                                     "inline", "--quiet"]))
    assert stdout.startswith("made 2 scenes")
    return out, stdout


@pytest.fixture(scope="module")
def store(built):
    return built[0]


# ---------------------------------------------------------------------------- 1. the recipe
def test_the_readme_recipe_runs_end_to_end(store, tmp_path):
    (tmp_path / "tiny_model.yaml").write_text(TINY_MODEL)
    model = str(tmp_path / "models" / "tiny.pt")
    stdout = ok(runner.invoke(data, ["train", "--dataset", store, "--out", model, "--steps", "3", "--config",
                                     str(tmp_path / "tiny_model.yaml"), "--device", "cpu"]))
    assert "trained 3 steps" in stdout and os.path.exists(model)
    results = str(tmp_path / "results")
    n_test = len(open_dataset(store).problems_in_split("test"))
    limit = min(2, n_test)
    # a 3-step model solves nothing; the expert beside it succeeds, so the report has something to show
    for planner in (["diffusion", "--planner-arg", f"checkpoint={model!r}"], ["expert"]):
        stdout = ok(runner.invoke(bench, ["run", "--planner", *planner, "--dataset", store, "--limit", str(limit),
                                          "--out", results]))
        assert re.search(rf": \d+/{limit} succeeded; failures: ", stdout), stdout
    stdout = ok(runner.invoke(bench, ["report", results, "--out", str(tmp_path / "report")]))
    assert stdout.startswith("wrote ") and os.path.exists(tmp_path / "report" / "report.md")
    assert "note:" not in stdout  # the reference, expert, is there
    stdout = ok(runner.invoke(bench, ["report", results, "--out", str(tmp_path / "other"), "--reference", "bitstar"]))
    assert "no run of --reference bitstar" in stdout and "planners there: diffusion, expert" in stdout


# ---------------------------------------------------------------------- 4. silent emptiness
def test_an_empty_split_is_an_error_that_says_what_the_splits_hold(store, tmp_path):
    ds = open_dataset(store)
    assert len(ds.problems_in_split("val")) == 0  # 2 scenes: a train and a test one
    res = runner.invoke(bench, ["run", "--planner", "linear", "--dataset", store, "--split", "val", "--out",
                                str(tmp_path / "r")])
    assert res.exit_code == 1 and len(res.output.strip().splitlines()) == 1, res.output
    sizes = ", ".join(f"{s} {len(ds.problems_in_split(s))}" for s in SPLITS)
    assert f"the val split of {store} has no problems (problems per split: {sizes})" in res.output
    assert not os.path.exists(tmp_path / "r" / "results.sqlite")


def test_run_says_how_many_scenes_each_split_got_and_which_are_empty(built):
    path, stdout = built
    n = np.bincount(open_dataset(path).scene_columns()["split"], minlength=len(SPLITS))
    assert n[SPLITS.index("val")] == 0  # so the warning below must be there
    line = next(ln for ln in stdout.splitlines() if ln.startswith("scenes per split: "))
    assert line.startswith("scenes per split: " + ", ".join(f"{s} {k}" for s, k in zip(SPLITS, n)))
    assert line.endswith("no val scene: splits are 8/1/1 per block of 10 scenes")


def _printed_tally(stdout: str) -> tuple[int, int]:
    m = re.search(r"\b(\d+)/(\d+) succeeded", stdout)
    return int(m[1]), int(m[2])


def test_a_resumed_run_and_score_print_the_totals(store, tmp_path):
    from benchmark.results import read_entries

    out = str(tmp_path / "r")
    first = ok(runner.invoke(bench, ["run", "--planner", "linear", "--dataset", store, "--limit", "1", "--out", out]))
    again = ok(runner.invoke(bench, ["run", "--planner", "linear", "--dataset", store, "--limit", "2", "--out", out]))
    rows = [r for e in read_entries(os.path.join(out, "results.sqlite")) for r in e["rows"]]
    assert len(rows) == 2 and _printed_tally(first)[1] == 1
    assert _printed_tally(again) == (sum(bool(r["success"]) for r in rows), 2)
    assert "(1 of them from an earlier run)" in again
    done = ok(runner.invoke(bench, ["run", "--planner", "linear", "--dataset", store, "--limit", "2", "--out", out]))
    assert _printed_tally(done) == _printed_tally(again)  # nothing left to do: still the totals, not 0/0

    ds = open_dataset(store)
    test = ds.problems_in_split("test")
    trajectories = str(tmp_path / "mine.npz")
    np.savez(trajectories, problem=test, waypoints=ds["problems/trajectory"][...][test],
             dt=ds["problems/dt"][...][test])
    stdout = ok(runner.invoke(bench, ["score", "--trajectories", trajectories, "--dataset", store, "--out", out]))
    scored = [r for e in read_entries(os.path.join(out, "results.sqlite")) if e["name"] == "mine" for r in e["rows"]]
    assert f"scored {len(test)} trajectories now" in stdout
    assert _printed_tally(stdout) == (sum(bool(r["success"]) for r in scored), len(test))


# ------------------------------------------------------------------------- 5. stats, info
def test_stats_and_info_of_a_store_print_drops_and_na_for_what_it_does_not_keep(store):
    counts = zarr.open_group(store, mode="r").attrs["counts"]
    assert sum(counts["dropped"].values()) > 0  # the tiny run drops problems: the check below can fail
    table = json.loads(ok(runner.invoke(data, ["stats", store, "--json"])))
    for reason, n in counts["dropped"].items():
        assert table["all"][f"drop_{reason}"] == n
    for kind in ("cubby", "tabletop"):
        assert all(table[kind][f"drop_{r}"] is None for r in counts["dropped"])  # totals only in a store
    assert all(row[f"targets_{s}"] is None for row in table.values() for s in ("min", "mean", "max"))
    text = ok(runner.invoke(data, ["stats", store]))
    assert re.search(r"targets_mean\s+n/a\s+n/a\s+n/a", text) and "n/a: not kept in a dataset store" in text
    info = ok(runner.invoke(data, ["info", store]))
    assert "dropped at sampling: " + ", ".join(f"{k} {v}" for k, v in counts["dropped"].items()) in info


def test_summarize_marks_unknown_cells_none():
    from datagen.store.stats import columns, summarize
    from datagen.world.scene import Cuboid, Scene

    scenes = [Scene.from_primitives(k, [Cuboid(np.array([0.6, 0, 0.2]), np.array([0.1, 0.1, 0.1]))])
              for k in ("cubby", "tabletop")]
    table = summarize(scenes, drop_totals={"goal_no_ik": 3}, has_targets=False)
    assert table["all"]["drop_goal_no_ik"] == 3 and table["all"]["drop_start_no_ik"] == 0
    assert table["cubby"]["drop_goal_no_ik"] is None and table["cubby"]["targets_max"] is None
    assert table["cubby"]["cuboids_max"] == 1 and list(table["all"]) == columns()
    assert summarize(scenes)["all"]["targets_max"] == 0  # scenes of our own know their (no) targets


# ---------------------------------------------------------------------------------- 3. help
@pytest.mark.parametrize("app", [data, bench])
def test_version(app):
    assert ok(runner.invoke(app, ["--version"])).strip() == f"seeder {package_version()}"


def test_help_shows_flags_as_flags_and_the_configs_defaults():
    from pipelines.config import RunConfig

    info = ok(runner.invoke(data, ["info", "--help"]))
    assert re.search(r"^\s+--json\s+print JSON", info, re.M) and "<bool>" not in info
    run = ok(runner.invoke(data, ["run", "--help"]))
    d = RunConfig()
    assert f"else {d.scenes.count})" in run and f"else {d.workers})" in run and "<bool>" not in run
    assert "Example: seeder-data run --scenes 32 --workers 2 --seed 0 --out data/dataset.zarr\n" in run  # unwrapped
    for stage in ("scenes", "problems", "solve", "render"):
        text = ok(runner.invoke(data, [stage, "--help"]))
        assert re.search(r"--workers <int>\s+local dask worker processes", text), stage
        assert re.search(r"--scheduler <str>\s+tcp://host:port", text), stage


# -------------------------------------------------------------------------------- 6. show
def _trajectory_arms(path) -> int:
    """Coloured pixels (not grey, white or black: the obstacles, the panes, the text) of the picture's
    trajectory panel (lower left): the arms drawn along the trajectory."""
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    panel = img[img.shape[0] // 2:, : img.shape[1] // 2]
    return int(np.sum(panel.max(axis=-1) - panel.min(axis=-1) > 40))


def test_show_draws_the_trajectory_titles_views_and_never_overwrites(store, tmp_path):
    from datagen.store.picture import draw_problem

    out = tmp_path / "pics"
    stdout = ok(runner.invoke(data, ["show", store, "--problem", "0", "--out", str(out)]))
    ds = open_dataset(store)
    n_views = len(ds.views_of(0))
    assert n_views > 0
    assert stdout.split() == [str(out / "dataset_problem_0_scene.png")] + [
        str(out / f"dataset_problem_0_view_{k}.png") for k in range(n_views)]  # named after dataset.zarr
    bare = draw_problem(ds.scene(ds.problem(0).scene), ds.problem(0), tmp_path / "bare.png")
    assert _trajectory_arms(out / "dataset_problem_0_scene.png") > _trajectory_arms(bare) + 500  # its arms
    before = os.path.getmtime(out / "dataset_problem_0_scene.png")
    res = runner.invoke(data, ["show", store, "--problem", "0", "--out", str(out)])
    assert res.exit_code == 1 and "dataset_problem_0_scene.png exists; pass --overwrite" in res.output
    assert os.path.getmtime(out / "dataset_problem_0_scene.png") == before
    ok(runner.invoke(data, ["show", store, "--problem", "0", "--out", str(out), "--overwrite"]))

    import shutil

    blind = str(tmp_path / "blind.zarr")  # the same store, with no view showing any goal
    shutil.copytree(store, blind)
    views = zarr.open_group(blind, mode="r+")["problems/views"]
    views[...] = -1
    stdout = ok(runner.invoke(data, ["show", blind, "--problem", "0", "--out", str(tmp_path / "blind")]))
    assert "no kept view shows problem 0's goal" in stdout and sorted(os.listdir(tmp_path / "blind")) == [
        "blind_problem_0_scene.png"]


def test_view_titles_name_the_view_and_its_camera(store):
    from pipelines.commands.show import camera_title

    view = open_dataset(store).views_of(0)[0]
    x, y, z = view.T_base_cam[:3, 3]
    assert camera_title(view).startswith(f"camera at ({x:.2f}, {y:.2f}, {z:.2f}) m")


# ------------------------------------------------------------------------------ 7. devices
def test_train_on_a_device_torch_cannot_use_is_one_line(store, tmp_path, monkeypatch):
    import torch

    from pipelines.commands.train import check_device

    monkeypatch.setattr(torch.version, "cuda", None)  # a CPU build, whatever this machine has
    res = runner.invoke(data, ["train", "--dataset", store, "--out", str(tmp_path / "m.pt"), "--device", "cuda"])
    assert res.exit_code == 1 and len(res.output.strip().splitlines()) == 1
    assert "CUDA is not available in this torch build" in res.output and not os.path.exists(tmp_path / "m.pt")
    with pytest.raises(ValueError, match="--device must be cpu, cuda or cuda:N, got 'gpu'"):
        check_device("gpu")
    monkeypatch.setattr(torch.version, "cuda", "12.4")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ValueError, match="this torch build has CUDA but no GPU is visible"):
        check_device("cuda:0")
    check_device("cpu")
    check_device(None)


# -------------------------------------------------------------------------------- 8. noise
def test_our_commands_print_no_pybullet_or_egl_banners(store):
    res = subprocess.run([os.path.join(BIN, "seeder-data"), "validate", store, "--sample", "2"], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("valid: 2 scenes")  # it rendered (the re-render check), so pybullet was loaded
    assert not [b for b in BANNERS if b in res.stdout + res.stderr], res.stdout + res.stderr


def test_c_output_silenced_hides_fd_writes_only_inside(capfd):
    from datagen.runtime.quiet import c_output_silenced

    with c_output_silenced((1, 2)):
        os.write(1, b"hidden out\n")
        os.write(2, b"hidden err\n")
    os.write(2, b"shown\n")
    out, err = capfd.readouterr()
    assert out == "" and err == "shown\n"


# ---------------------------------------------------------------------- 9. the default model
def test_the_default_checkpoint_is_the_projects_and_its_absence_says_how_to_choose_one():
    from benchmark.planners.diffusion import DEFAULT_CHECKPOINT, diffusion

    assert DEFAULT_CHECKPOINT == os.path.join(ROOT, "models", "diffusion.pt")
    if os.path.exists(DEFAULT_CHECKPOINT):
        pytest.skip("a trained model is at the default path")
    with pytest.raises(ValueError, match=r"no model at the default checkpoint .*--planner-arg checkpoint=PATH"):
        diffusion()


# ------------------------------------------------------------------- 10. a self-describing store
def test_a_store_describes_itself_to_plain_zarr(store):
    root = zarr.open_group(store, mode="r", use_consolidated=True)  # fails without consolidated metadata
    assert set(ARRAYS) <= {f"{g}/{n}" for g, grp in root.groups() for n, _ in grp.arrays()}
    assert "quaternions w, x, y, z" in root.attrs["conventions"]
    for name, spec in ARRAYS.items():
        attrs = root[name].attrs
        assert attrs["description"] == spec.description and attrs.get("units", "") == spec.units, name
    assert root["views/depth"].attrs["units"] == "mm" and "0 = no return" in root["views/depth"].attrs["description"]
    assert root["problems/dt"].attrs["units"] == "s" and root["problems/trajectory"].attrs["units"] == "rad"
    assert "w, x, y, z" in root["scenes/cuboid_quats"].attrs["description"]
    assert root["scenes/kind"].attrs["labels"] == list(ARRAYS["scenes/kind"].labels)
