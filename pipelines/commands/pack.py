"""``seeder-data pack``: the finished batches of a work folder into the zarr store."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def pack(
        work: str = typer.Option(..., "--work", help="work folder with all stages done"),
        out: str = typer.Option(None, "--out", help="dataset store (default: the work folder's config)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing dataset"),
    ):
        """Pack the batches into a sharded zarr v3 dataset (built under a temporary name, then renamed).

        \b
        Example: seeder-data pack --work data/work --out data/dataset.zarr
        """
        from datagen.dataset import check_target
        from pipelines.commands import cli_errors
        from pipelines.config import save_config, work_config
        from pipelines.execution import check_writable, store_bytes
        from pipelines.pack import pack as pack_batches

        with cli_errors():
            cfg = work_config(work, out=out)
            check_target(cfg.out, overwrite)  # before reading every batch, not only when writing
            check_writable(work, cfg.out)
            counts = pack_batches(cfg, overwrite=overwrite)
            save_config(cfg, f"{work}/config.yaml")
            typer.echo(f"{counts['scenes']} scenes, {counts['problems']} problems, {counts['views']} views "
                       f"-> {cfg.out} ({store_bytes(cfg.out) / 1e6:.1f} MB)")
