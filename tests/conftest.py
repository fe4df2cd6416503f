"""Fixtures shared by several test modules."""

import pytest


@pytest.fixture(scope="session")
def training_store(tmp_path_factory):
    """A tiny trainable store (test_diffusion_pipeline.write_store), written once and only read by the
    training tests."""
    from test_diffusion_pipeline import write_store

    path = str(tmp_path_factory.mktemp("training") / "ds.zarr")
    write_store(path)
    return path


@pytest.fixture(scope="module")
def renderer():
    """A 256² depth renderer (EGL where it loads), one per test module."""
    from render.depth import DepthRenderer

    r = DepthRenderer(256)
    yield r
    r.close()
