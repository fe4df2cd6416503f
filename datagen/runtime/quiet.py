"""pybullet without its chatter: its C code writes past Python's ``sys.stdout`` / ``sys.stderr``.

Importing pybullet prints ``pybullet build time: …`` on file descriptor 2, its EGL plugin prints
``EGL device choice: …`` (fd 2) and banners on fd 1 when it loads and unloads. A user of our command
lines sees none of it: the first import and the plugin calls go through here. It lives in
``datagen`` (the bottom of the package graph) because both ``datagen`` and ``render`` use pybullet.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def c_output_silenced(fds: tuple[int, ...] = (1, 2)) -> Iterator[None]:
    """Send what C code writes to file descriptors ``fds`` to /dev/null for the block (Python's own
    buffered output is flushed first, so it is not lost)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    with open(os.devnull, "wb") as null:
        for fd in fds:
            os.dup2(null.fileno(), fd)
    try:
        yield
    finally:
        for fd, copy in zip(fds, saved):
            os.dup2(copy, fd)
            os.close(copy)


def pybullet():
    """The ``pybullet`` module, imported (once per process) without its build banner."""
    if "pybullet" not in sys.modules:
        with c_output_silenced((2,)):
            import pybullet  # noqa: F401 - the import is the point
    return sys.modules["pybullet"]
