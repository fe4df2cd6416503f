"""``seeder-data pack``: the finished batches of a work folder into the zarr store."""

from __future__ import annotations

import contextlib

import typer

from pipelines.commands import SCHEDULER_HELP, WORKERS_HELP


def register(app: typer.Typer) -> None:
    @app.command()
    def pack(
        work: str = typer.Option(..., "--work", help="work folder with all stages done"),
        out: str = typer.Option(None, "--out", help="dataset store (default: the work folder's config)"),
        workers: int = typer.Option(None, "--workers", help=WORKERS_HELP),
        scheduler: str = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing dataset"),
        quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    ):
        """Pack the batches into a sharded zarr v3 dataset (built under a temporary name, then renamed);
        dask tasks write whole shards each.

        \b
        Example: seeder-data pack --work data/work --out data/dataset.zarr --workers 2
        """
        from datagen.store.dataset import check_target, check_writable, store_bytes
        from pipelines.commands import cli_errors
        from pipelines.commands.info import cost_line, store_cost
        from pipelines.config import override, save_config, work_config
        from pipelines.execution import make_progress, setup_log
        from pipelines.executor import Executor, for_workers
        from pipelines.pack import pack as pack_batches

        with cli_errors():
            cfg = work_config(work, out=out)
            check_target(cfg.out, overwrite)  # before reading every batch, not only when writing
            check_writable(work, cfg.out)
            run = override(cfg, workers=workers, scheduler=scheduler)  # how to run it: not saved
            setup_log(work)
            progress = None if quiet else make_progress()
            with Executor(run.workers, run.scheduler) as ex, (progress or contextlib.nullcontext()):
                counts = pack_batches(for_workers(run, ex), overwrite, ex, progress)
            save_config(cfg, f"{work}/config.yaml")
            typer.echo(f"{counts['scenes']} scenes, {counts['problems']} problems, {counts['views']} views "
                       f"-> {cfg.out} ({store_bytes(cfg.out) / 1e6:.1f} MB)")
            typer.echo(cost_line(store_cost(cfg.out)))
