"""Fixtures shared by several test modules."""

import pytest


@pytest.fixture(scope="module")
def renderer():
    """A 256² depth renderer (EGL where it loads), one per test module."""
    from render.depth import DepthRenderer

    r = DepthRenderer(256)
    yield r
    r.close()
