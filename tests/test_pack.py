"""Pack on workers: the store a 2-worker pack writes is, byte for byte, the one a single streaming writer
writes; its arrays are the batches concatenated; normalisation keeps numpy's bits; costs are recorded;
a finished run drops its render batches yet reruns as a no-op and extends (real stages, tiny settings)."""

import ctypes
import ctypes.util
import os
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import yaml
import zarr
from typer.testing import CliRunner

from datagen.store.dataset import ARRAYS, DatasetWriter, Layout, normalization
from datagen.store.splits import SPLITS
from pipelines import batches
from pipelines.batches import STAGES, batch_cpu_seconds, load, n_batches
from pipelines.cli import app
from pipelines.config import from_dict, override
from pipelines.execution import up_to_date
from pipelines.executor import PipelineError
from pipelines.pack import pack
from pipelines.pack_tasks import running_sum

# 4 one-scene batches; shards of 4 problems and 2 views, so batches straddle shard boundaries; 128² depth:
# large enough for the system zstd to compress differently from blosc's own (test_blosc_... below)
TINY = {"scenes": {"count": 4, "batch_size": 1, "kinds": ["cubby", "tabletop"]}, "problems": {"n": 1},
        "solve": {"use_graph": False, "isolate": False,
                  "expert": {"attempts": 1, "n_seeds": 4, "optimizer": {"iterations": 15}}},
        "render": {"resolution": 128},
        "pack": {"chunk_rows": 2, "shard_rows": 4, "view_chunk_rows": 1, "view_shard_rows": 2}}


CLI = os.path.join(os.path.dirname(sys.executable), "seeder-data")


def files(store) -> dict[str, bytes]:
    return {os.path.relpath(os.path.join(d, f), store): open(os.path.join(d, f), "rb").read()
            for d, _, fs in os.walk(store) for f in fs}


def without_cost(attrs) -> dict:
    return {k: v for k, v in dict(attrs).items() if k != "cost"}


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A finished work folder, kept, and its config; made by ``seeder-data run`` inline in a child, which
    packed ``cli.zarr`` in the process that rendered (this process never loads the EGL stack)."""
    tmp = tmp_path_factory.mktemp("pack")
    (tmp / "tiny.yaml").write_text(yaml.safe_dump({**TINY, "scheduler": "inline"}))
    res = subprocess.run([CLI, "run", "--config", str(tmp / "tiny.yaml"), "--out", str(tmp / "cli.zarr"),
                          "--work", str(tmp / "w"), "--keep-work", "--quiet"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    return from_dict({**TINY, "out": str(tmp / "one.zarr"), "work": str(tmp / "w"), "scheduler": "inline"})


@pytest.fixture(scope="module")
def packed(work):
    """The work folder packed in this process, and again by a local cluster of two workers."""
    pack(work)
    two = override(work, out=work.out.replace("one", "two"), workers=2, scheduler=None)
    pack(two)
    return work.out, two.out


def test_running_sum_rounds_as_one_numpy_sum():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(3000, 7)) * 10.0 ** rng.integers(-6, 7, (3000, 7))  # order matters at these scales
    total = None
    for part in np.split(q, np.sort(rng.choice(np.arange(1, 3000), 40, replace=False))):
        total = running_sum(total, part)
    total = running_sum(total, q[:0])  # an empty batch changes nothing
    assert np.array_equal(total, q.sum(0))
    partials = sum(p.sum(0) for p in np.split(q, [1000, 2000]))  # what a merge of partial sums gives
    assert not np.array_equal(partials, q.sum(0))  # so the test above can fail


def test_two_workers_write_the_bytes_of_one_streaming_writer(work, packed, tmp_path):
    one, two = packed
    f1, f2 = files(one), files(two)
    assert f1.keys() == f2.keys() and len(f1) > len(ARRAYS) * 2  # several shards per group
    # only the root may differ: its cost attribute holds measured core-seconds (equal when the
    # rounded timings happen to agree)
    assert [k for k in f1 if k != "zarr.json" and f1[k] != f2[k]] == []
    cli = work.out.replace("one", "cli")  # packed where it was rendered
    f0 = files(cli)
    assert f1.keys() == f0.keys() and [k for k in f1 if k != "zarr.json" and f1[k] != f0[k]] == []
    z1, z2 = zarr.open_group(one, mode="r"), zarr.open_group(two, mode="r")
    assert without_cost(z1.attrs) == without_cost(z2.attrs) == without_cost(zarr.open_group(cli, mode="r").attrs)
    # the same arrays and attributes streamed through DatasetWriter by one process, as pack did before
    ref = str(tmp_path / "ref.zarr")
    rows = {g: z1[f"{g}/{'kind' if g == 'scenes' else 'scene'}"].shape[0] for g in ("scenes", "problems", "views")}
    dims = {"K": z1["scenes/cuboid_centers"].shape[1], "C": z1["scenes/cylinder_centers"].shape[1],
            "G": z1["problems/goal_ik"].shape[1], "M": z1["problems/views"].shape[1],
            "H": z1["views/depth"].shape[1], "W": z1["views/depth"].shape[2]}
    w = DatasetWriter(ref, rows, dims, dict(z1.attrs), layout=Layout(**TINY["pack"]))
    for start in range(0, max(rows.values()), 3):  # blocks that match no shard
        w.append({n: z1[n][start:start + 3] for n in ARRAYS if start < z1[n].shape[0]})
    w.close()
    assert files(ref) == f1


def test_pack_holds_the_batches_concatenated_with_numpy_normalisation_and_costs(work, packed):
    z = zarr.open_group(packed[0], mode="r")
    B = n_batches(work)
    pb, vb, rb = ([load(work, s, b) for b in range(B)] for s in ("problems", "solve", "render"))
    ok = [v["solved"] for v in vb]
    cat = lambda xs: np.concatenate(list(xs))  # noqa: E731
    np.testing.assert_array_equal(z["problems/trajectory"][...],
                                  cat(v["trajectory"][k] for v, k in zip(vb, ok)).astype(np.float32))
    np.testing.assert_array_equal(z["problems/start_q"][...], cat(p["start_q"][k] for p, k in zip(pb, ok)))
    np.testing.assert_array_equal(z["views/depth"][...], cat(r["depth"] for r in rb))
    np.testing.assert_array_equal(z["views/scene"][...], cat(r["view_scene"] for r in rb))
    pv = z["problems/views"][...]
    assert (pv >= 0).any() and np.all(z["views/scene"][...][pv[pv >= 0]] == np.broadcast_to(
        z["problems/scene"][...][:, None], pv.shape)[pv >= 0])  # view rows shifted across batches
    train = np.isin(z["problems/scene"][...], np.flatnonzero(z["scenes/split"][...] == SPLITS.index("train")))
    expected = normalization(cat(v["trajectory"][k] for v, k in zip(vb, ok))[train])
    assert z.attrs["normalization"] == expected  # same bits: the floats compare exactly
    cost = z.attrs["cost"]
    for stage in STAGES:
        assert cost["cpu_seconds"][stage] == round(sum(batch_cpu_seconds(work, stage, b) for b in range(B)), 3)
    assert cost["cpu_seconds"]["pack"] > 0 and cost["cpu_seconds"]["solve"] > 0
    assert cost["total_cpu_seconds"] == pytest.approx(sum(cost["cpu_seconds"].values()), abs=1e-6)
    assert cost["per_problem"] == pytest.approx(cost["total_cpu_seconds"] / z.attrs["counts"]["problems"])
    assert cost["per_view"] == pytest.approx(cost["total_cpu_seconds"] / z.attrs["counts"]["views"])


def _flip_member_byte(path: str, member: str) -> None:
    """Flip one byte in the middle of an npz member's data (the zip CRC of that member then fails)."""
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    with open(path, "r+b") as fh:
        fh.seek(info.header_offset + 26)
        name_len, extra_len = np.frombuffer(fh.read(4), "<u2")
        at = info.header_offset + 30 + int(name_len) + int(extra_len) + info.compress_size // 2
        fh.seek(at)
        byte = fh.read(1)
        fh.seek(at)
        fh.write(bytes([byte[0] ^ 0xFF]))


def test_bad_batches_fail_the_pack_in_one_line_and_leave_no_store(work, tmp_path):
    folder = tmp_path / "w"
    shutil.copytree(work.work_dir, folder)
    cfg = override(work, work=str(folder), out=str(tmp_path / "d.zarr"))
    _flip_member_byte(batches.batch_path(str(folder), "render", 2), "depth.npy")  # the count pass reads no depth
    with pytest.raises(PipelineError, match=r"^pack views rows \d+-\d+ failed: BatchInvalid: .*batch_00002.npz: "
                                            r"unreadable \(BadZipFile: Bad CRC-32"):
        pack(cfg)
    assert os.listdir(tmp_path) == ["w"]  # the temporary store is gone
    os.remove(batches.batch_path(str(folder), "render", 2))
    res = CliRunner().invoke(app, ["pack", "--work", str(folder), "--out", str(tmp_path / "d.zarr"), "--quiet"])
    assert res.exit_code == 1 and res.stderr.strip() == (f"error: {folder}/render/batch_00002.npz missing: run the "
                                                          "render stage first")


def test_a_finished_run_drops_its_render_batches_reruns_as_a_no_op_and_extends(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({**TINY, "scenes": {**TINY["scenes"], "count": 3}, "render": {"resolution": 24},
                                      "scheduler": "inline"}))
    out, work = tmp_path / "d.zarr", tmp_path / "w"
    url = f"file://{out}"  # a local store named by URL, as fsspec and zarr take it

    def run(*extra):
        res = CliRunner().invoke(app, ["run", "--quiet", "--config", str(config), "--out", url,
                                       "--work", str(work), *extra])
        assert res.exit_code == 0, res.output
        return res.output.strip().splitlines()

    lines = run()
    assert "dropped the render batches" in lines[-1] and lines[-2].startswith("cost: ")
    assert not [f for f in os.listdir(work / "render") if f.endswith(".npz")]
    assert os.path.exists(batches.batch_path(str(work), "solve", 2))  # the small batches stay
    cfg = from_dict({**yaml.safe_load(config.read_text()), "out": url, "work": str(work)})
    assert up_to_date(cfg)
    record = work / "dropped.json"
    saved = record.read_text()
    record.unlink()
    assert not up_to_date(cfg)  # without the record, the render batches are missing: a run would redo them
    record.write_text(saved)
    assert run() == [f"{url} is up to date with these settings; nothing to do (--overwrite rebuilds it)"]
    info = CliRunner().invoke(app, ["info", url])
    assert info.exit_code == 0 and "core-s per problem" in info.output.splitlines()[-1], info.output
    shutil.copytree(out, tmp_path / "three.zarr")
    lines = run("--scenes", "4", "--overwrite", "--keep-work")  # a longer run: re-renders the old scenes
    assert "dropped" not in lines[-1] and len(os.listdir(work / "render")) == 4
    log = (work / "pipeline.log").read_text().splitlines()
    assert any("solve: 1 batches computed, 3 already done" in line for line in log[-12:])
    assert any("render: 4 batches computed, 0 already done" in line for line in log[-12:])
    old, new = zarr.open_group(tmp_path / "three.zarr", mode="r"), zarr.open_group(out, mode="r")
    assert new.attrs["counts"]["scenes"] == 4 and new.attrs["counts"]["problems"] > old.attrs["counts"]["problems"]
    for name in ARRAYS:  # the first three scenes' rows are the old store's (paddings may have grown)
        a = old[name][...]
        b = new[name][: len(a)]
        np.testing.assert_array_equal(b[tuple(slice(0, n) for n in a.shape)], a, err_msg=name)


BLOSC = """
import ctypes, hashlib, sys
import numpy as np
if sys.argv[1] == "bound":
    from pipelines.pack_tasks import bind_blosc_zstd
    assert bind_blosc_zstd() and not bind_blosc_zstd()  # once: then blosc is loaded
if sys.argv[1] != "fresh":
    ctypes.CDLL(sys.argv[2], mode=ctypes.RTLD_GLOBAL)  # as the EGL stack loads it
import numcodecs
yy, xx = np.mgrid[0:128, 0:128]
depth = (800 + 3 * yy + 2 * xx + np.random.default_rng(0).integers(0, 3, (4, 128, 128))).astype(np.uint16)
blosc = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=1, typesize=2)
print(hashlib.sha256(blosc.encode(depth.view(np.uint8).ravel())).hexdigest())
"""


def test_blosc_compresses_with_its_own_zstd_whatever_is_loaded_later():
    lib = ctypes.util.find_library("zstd")
    if lib is None:
        pytest.skip("no system libzstd here: nothing can take the place of blosc's own")

    def encoded(mode: str) -> str:
        res = subprocess.run([sys.executable, "-c", BLOSC, mode, lib], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr[-2000:]
        return res.stdout

    fresh = encoded("fresh")
    if encoded("system") == fresh:
        pytest.skip(f"{lib} compresses as blosc's own zstd: nothing to guard against")
    assert encoded("bound") == fresh
