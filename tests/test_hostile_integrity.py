"""Silent corruption (issue #16): every chunk of a new store carries a CRC32C, so a flipped byte fails its
read; every shard is written, so a shard file lost in a copy is an error rather than zeros."""

import os

import numpy as np
import pytest
from test_dataset import make_columns, write
from typer.testing import CliRunner

from datagen.store.dataset import DatasetError, open_dataset, validate_structure
from datagen.store.loader import ShardLoader
from pipelines.cli import app


@pytest.fixture
def store(tmp_path):
    path = tmp_path / "d.zarr"
    cols, _ = make_columns(np.random.default_rng(0))
    cols["problems/origin"][:] = 0  # an all-zero array: its shards are still files
    write(path, cols)
    return path


def _shards(store, name):
    folder = os.path.join(store, *name.split("/"), "c")
    return sorted(os.path.join(d, f) for d, _, fs in os.walk(folder) for f in fs)


def test_a_flipped_byte_fails_its_read(store):
    shard = _shards(store, "problems/trajectory")[0]
    data = bytearray(open(shard, "rb").read())
    data[len(data) // 4] ^= 0x10  # inside the first inner chunk, not the shard index at the end
    open(shard, "wb").write(bytes(data))
    with pytest.raises(ValueError, match="checksum"):
        open_dataset(str(store))["problems/trajectory"][...]
    with pytest.raises(ValueError, match="checksum"):
        list(ShardLoader(str(store), "train", shuffle_buffer=0))


@pytest.mark.parametrize("name", ["problems/trajectory", "problems/origin", "views/scene"])
def test_a_missing_shard_file_is_an_error_not_zeros(store, name):
    shards = _shards(store, name)
    assert len(shards) >= 2  # all written, the all-zero array's too
    os.remove(shards[-1])
    with pytest.raises(DatasetError, match=f"{name}: .* shard files missing"):
        open_dataset(str(store))
    assert any("shard files missing" in e for e in validate_structure(open_dataset(str(store), check=False)))
    res = CliRunner().invoke(app, ["validate", str(store)])
    assert res.exit_code == 1 and f"{name}:" in res.output and "shard files missing" in res.output
