"""``seeder-data train``: train the diffusion seeder on a dataset."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def train(
        dataset: str = typer.Option(..., "--dataset", help="dataset store (zarr) made by `seeder-data run`"),
        out: str = typer.Option("models/diffusion.pt", "--out", help="checkpoint to write (resumed if it exists)"),
        steps: int = typer.Option(None, "--steps", help="optimizer steps (overrides the config)"),
        config: str = typer.Option(None, "--config", help="YAML of TrainConfig fields (model: {...} or paper)"),
        device: str = typer.Option(None, "--device", help="cpu or cuda (default: cuda when present)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="start over instead of resuming"),
    ):
        """Train the diffusion seeder; writes the checkpoint and a loss-curve PNG beside it.

        Example: seeder-data train --dataset data/dataset.zarr --out models/diffusion.pt --steps 4000
        """
        import dataclasses

        from pipelines.commands import cli_errors
        from pipelines.execution import check_writable

        with cli_errors():
            import os

            from diffusion.config import TrainConfig
            from pipelines.train import train as run

            cfg = TrainConfig.from_yaml(config) if config else TrainConfig()
            if steps is not None:
                if steps < 1:
                    raise ValueError(f"--steps must be >= 1, got {steps}")
                cfg = dataclasses.replace(cfg, steps=steps)
            check_writable(os.path.dirname(os.path.abspath(out)))
            run(dataset, out, cfg, overwrite=overwrite, device=device, log=typer.echo)
