"""The ``seeder-data`` commands, a module each (``register(app)``), the failures they report in one line, and
the help texts several share."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

WORKERS_HELP = "local dask worker processes (default: the work folder's config)"
SCHEDULER_HELP = ("tcp://host:port of a running dask scheduler, or inline (this process); default: the config's, else "
                  "a local cluster of --workers processes")


@contextlib.contextmanager
def cli_errors() -> Iterator[None]:
    """In a command: expected failures become ``error: <one line>`` on stderr and exit code 1
    (:mod:`datagen.runtime.cli_errors`)."""
    from datagen.runtime.cli_errors import failing_on
    from datagen.store.dataset import DatasetError
    from pipelines.batches import BatchInvalid
    from pipelines.config import ConfigError
    from pipelines.executor import PipelineError

    with failing_on(ConfigError, DatasetError, BatchInvalid, PipelineError, FileExistsError, FileNotFoundError,
                    PermissionError, NotADirectoryError, ValueError):
        yield
