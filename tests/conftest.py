"""Fixtures shared by several test modules."""

import os

import pytest

# Code under test sets NUMBA_NUM_THREADS to 1 in this process (datagen.runtime.threads), and test runners
# restore the environment afterwards; numba refuses to compile a kernel once the variable differs from the
# pool it launched (a clean clone compiles every kernel on first use). One value for the whole session.
os.environ["NUMBA_NUM_THREADS"] = "1"


@pytest.fixture(scope="session")
def training_store(tmp_path_factory):
    """A tiny trainable store (test_diffusion_pipeline.write_store), written once and only read by the
    training tests."""
    from test_diffusion_pipeline import write_store

    path = str(tmp_path_factory.mktemp("training") / "ds.zarr")
    write_store(path)
    return path


@pytest.fixture(scope="session")
def loader_store(tmp_path_factory):
    """``(path, columns)`` of a store of 20 scenes, 3 problems and 2 views each (test_dataset.make_columns),
    4 views a shard: 10 shards of unequal sample counts. Written once and only read, by the loader tests
    (test_loader, test_training_data)."""
    import numpy as np
    from test_dataset import make_columns, write

    cols, _ = make_columns(np.random.default_rng(2), S=20, per_scene=3, views_per_scene=2)
    path = str(tmp_path_factory.mktemp("loader") / "d.zarr")
    write(path, cols)
    return path, cols


@pytest.fixture(scope="module")
def renderer():
    """A 256² depth renderer (EGL where it loads), one per test module."""
    from render.depth import DepthRenderer

    r = DepthRenderer(256)
    yield r
    r.close()
