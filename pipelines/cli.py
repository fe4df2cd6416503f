"""``seeder-data``: the dataset pipeline's commands.

Each module in ``pipelines/commands/`` defines ``register(app)`` adding its commands, so a stage's
command lives next to nothing but itself.
"""

from __future__ import annotations

import importlib
import pkgutil

import typer

import pipelines.commands
from datagen.runtime.cli_errors import version_callback

app = typer.Typer(
    name="seeder-data",
    help="Make training data for learned motion-planning seeders.\n\n"
    "Example: seeder-data run --scenes 24 --out data/dataset.zarr",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # click's plain help: flags shown as flags, docstring line breaks re-flowed
)


@app.callback()
def _options(version: bool = typer.Option(False, "--version", callback=version_callback, is_eager=True,
                                          help="print the version and exit")) -> None:
    pass

for _mod in sorted(pkgutil.iter_modules(pipelines.commands.__path__), key=lambda m: m.name):
    importlib.import_module(f"pipelines.commands.{_mod.name}").register(app)


def main() -> None:
    app()
