"""The command lines' conventions, shared by ``seeder-data`` and ``seeder-bench``: errors and ``--version``.

An expected failure (bad input, a missing file, a run that cannot go on) is one line
``error: <message>`` on stderr and exit code :data:`EXIT_CODE`; a traceback means a bug. It lives in
``datagen``, the bottom of the package graph, so both CLIs can import it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import NoReturn

EXIT_CODE = 1


def fail(msg: str) -> NoReturn:
    """Print ``error: msg`` on stderr and end the command with :data:`EXIT_CODE`."""
    import typer

    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(EXIT_CODE)


@contextlib.contextmanager
def failing_on(*kinds: type[BaseException]) -> Iterator[None]:
    """Exceptions of ``kinds`` raised in the block :func:`fail` with their message's first line."""
    try:
        yield
    except kinds as e:
        fail(str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__)


def version_callback(value: bool) -> None:
    """The ``--version`` option of both command lines (eager): print ``seeder <version>`` and exit 0."""
    import typer

    from datagen import package_version

    if value:
        typer.echo(f"seeder {package_version()}")
        raise typer.Exit()
