"""The ``seeder-data`` commands, a module each (``register(app)``), and the failures they report in one line."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def cli_errors() -> Iterator[None]:
    """In a command: expected failures become ``error: <one line>`` on stderr and exit code 1
    (:mod:`datagen.cli_errors`)."""
    from datagen.cli_errors import failing_on
    from datagen.dataset import DatasetError
    from pipelines.batches import BatchInvalid
    from pipelines.config import ConfigError
    from pipelines.execution import PipelineError

    with failing_on(ConfigError, DatasetError, BatchInvalid, PipelineError, FileExistsError, FileNotFoundError,
                    PermissionError, NotADirectoryError, ValueError):
        yield
