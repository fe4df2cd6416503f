"""``seeder-data train``: train the diffusion seeder on a dataset."""

from __future__ import annotations

import typer


def check_device(device: str | None) -> None:
    """Raise a one-line ValueError for a ``--device`` this torch cannot train on (rather than torch's
    traceback from deep inside the first ``.to(device)``); None (pick one) always passes."""
    import torch

    if device is None:
        return
    try:
        dev = torch.device(device)
    except RuntimeError:
        raise ValueError(f"--device must be cpu, cuda or cuda:N, got {device!r}") from None
    if dev.type != "cuda":
        return
    if torch.version.cuda is None:
        raise ValueError(f"--device {device}: CUDA is not available in this torch build (torch {torch.__version__}); "
                         "use --device cpu, or install a CUDA build of torch")
    if not torch.cuda.is_available():
        raise ValueError(f"--device {device}: this torch build has CUDA but no GPU is visible; use --device cpu")
    if dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"--device {device}: only {torch.cuda.device_count()} CUDA device(s) visible")


def register(app: typer.Typer) -> None:
    from diffusion.config import TrainConfig  # light: no torch

    @app.command()
    def train(
        dataset: str = typer.Option(..., "--dataset", help="dataset store (zarr) made by `seeder-data run`"),
        out: str = typer.Option("models/diffusion.pt", "--out", help="checkpoint to write (resumed if it exists)"),
        steps: int = typer.Option(None, "--steps", help=f"optimizer steps (the config's, else {TrainConfig().steps})"),
        config: str = typer.Option(None, "--config", help="YAML of TrainConfig fields (model: {...} or paper)"),
        device: str = typer.Option(None, "--device", help="cpu or cuda (default: cuda when present)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="start over instead of resuming"),
    ):
        """Train the diffusion seeder; writes the checkpoint and a loss-curve PNG beside it.

        \b
        Example: seeder-data train --dataset data/dataset.zarr --out models/diffusion.pt --steps 4000
        """
        import dataclasses

        from pipelines.commands import cli_errors
        from pipelines.execution import check_writable

        with cli_errors():
            import os

            from pipelines.train import train as run

            check_device(device)
            cfg = TrainConfig.from_yaml(config) if config else TrainConfig()
            if steps is not None:
                if steps < 1:
                    raise ValueError(f"--steps must be >= 1, got {steps}")
                cfg = dataclasses.replace(cfg, steps=steps)
            check_writable(os.path.dirname(os.path.abspath(out)))
            run(dataset, out, cfg, overwrite=overwrite, device=device, log=typer.echo)
