"""``seeder-data train``: train the diffusion seeder on a dataset; ``seeder-data export-model``: its inference file."""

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


def check_processes(nproc: int, device: str | None) -> None:
    """One-line ValueError for an ``--nproc`` this machine cannot run (a rank per GPU on CUDA)."""
    import torch

    if nproc < 1:
        raise ValueError(f"--nproc must be >= 1, got {nproc}")
    cuda = torch.device(device).type == "cuda" if device else torch.cuda.is_available()
    if cuda and nproc > torch.cuda.device_count():
        raise ValueError(f"--nproc {nproc} on CUDA needs a GPU per process; {torch.cuda.device_count()} visible")


def register(app: typer.Typer) -> None:
    from diffusion.config import TrainConfig  # light: no torch
    from pipelines.train import LOADER_WORKERS

    d = TrainConfig()
    drops = {0: "never", 1: "once", 2: "twice"}.get(d.lr_drops, f"{d.lr_drops} times")
    help_text = f"""Train the diffusion seeder until its val loss plateaus (or a step cap, or --epochs); writes the
        checkpoint (the best EMA weights in it, for the planners) and a loss-curve PNG beside it.

        By default the val loss (EMA model, first {d.val_samples} val samples) is evaluated every {d.val_every} steps;
        after {d.patience} evaluations without a {d.plateau_tol:.0%} improvement the learning rate drops x{d.lr_drop},
        {drops}, and the next such plateau ends the run; {d.steps:,} steps at most. Rerun the same command to
        resume a stopped run.

        \b
        Example: seeder-data train --dataset data/dataset.zarr --out models/diffusion.pt
        20 epochs, cosine learning rate: seeder-data train --dataset data/dataset.zarr --epochs 20
        5,000 steps exactly: seeder-data train --dataset data/dataset.zarr --steps 5000 --patience 0
        Two processes: seeder-data train --dataset data/dataset.zarr --nproc 2
        (or: torchrun --nproc_per_node 2 --no-python seeder-data train --dataset data/dataset.zarr)
        """

    @app.command(help=help_text)
    def train(
        dataset: str = typer.Option(..., "--dataset", help="dataset store (zarr) made by `seeder-data run`"),
        out: str = typer.Option("models/diffusion.pt", "--out", help="checkpoint to write (resumed if it exists)"),
        steps: int = typer.Option(None, "--steps", help=f"step cap (the config's, else {d.steps:,}; "
                                  "with --patience 0, exactly this many steps)"),
        epochs: int = typer.Option(None, "--epochs", help="train this many passes over the train split (cosine "
                                   "learning rate over them); turns the plateau stop off unless --patience is "
                                   "given"),
        patience: int = typer.Option(None, "--patience", help="val evaluations without improvement that make a "
                                     f"plateau (the config's, else {d.patience}; 0: no plateau stop)"),
        config: str = typer.Option(None, "--config", help="YAML of TrainConfig fields (model: {...} or paper)"),
        device: str = typer.Option(None, "--device", help="cpu or cuda (default: cuda when present)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="start over instead of resuming"),
        loader_workers: int = typer.Option(LOADER_WORKERS, "--loader-workers",
                                           help="DataLoader worker processes per training process (0: load in it)"),
        nproc: int = typer.Option(1, "--nproc", help="training processes (DistributedDataParallel: gloo on CPU, "
                                  "a GPU each with nccl on CUDA); each takes batch / N samples a step"),
    ):
        import dataclasses

        from datagen.store.dataset import check_writable
        from pipelines.commands import cli_errors

        with cli_errors():
            import os

            from pipelines.train import train as run

            check_device(device)
            check_processes(nproc, device)
            cfg = TrainConfig.from_yaml(config) if config else TrainConfig()
            for flag, value in (("--steps", steps), ("--epochs", epochs)):
                if value is not None and value < 1:
                    raise ValueError(f"{flag} must be >= 1, got {value}")
            if patience is not None and patience < 0:
                raise ValueError(f"--patience must be >= 0, got {patience}")
            if epochs is not None and patience is None:
                patience = 0  # E epochs asked for: all of them
            given = {"steps": steps, "epochs": epochs, "patience": patience}
            cfg = dataclasses.replace(cfg, **{k: v for k, v in given.items() if v is not None})
            check_writable(os.path.dirname(os.path.abspath(out)))
            run(dataset, out, cfg, overwrite=overwrite, device=device, log=typer.echo, workers=loader_workers,
                nproc=nproc)

    @app.command("export-model")
    def export_model(
        checkpoint: str = typer.Option("models/diffusion.pt", "--checkpoint", help="training checkpoint to export"),
        out: str = typer.Option(None, "--out", help="model file to write (default: CHECKPOINT with .model.pt)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing OUT"),
    ):
        """Write the inference file of a training checkpoint: EMA weights, model config and normalisation
        only (no optimizer or history), read weights-only; the diffusion planners take either file.

        \b
        Example: seeder-data export-model --checkpoint models/diffusion.pt --out models/diffusion.model.pt
        then:    seeder-bench run --planner diffusion --planner-arg checkpoint=models/diffusion.model.pt ...
        """
        from datagen.store.dataset import check_writable
        from pipelines.commands import cli_errors

        with cli_errors():
            import os

            from datagen.robot.model import default_robot
            from diffusion.checkpoint import export_model as export
            from diffusion.seeder import Seeder

            target = out or os.path.splitext(checkpoint)[0] + ".model.pt"
            if os.path.abspath(target) == os.path.abspath(checkpoint):
                raise ValueError(f"--out {target} is the checkpoint itself: pick another path")
            if os.path.exists(target) and not overwrite:
                raise FileExistsError(f"{target} exists; pass --overwrite to replace it")
            check_writable(os.path.dirname(os.path.abspath(target)))
            robot = default_robot()
            export(checkpoint, target, robot.urdf_hash)
            Seeder.load(target, device="cpu", robot=robot)  # it loads the way the planners load it
            mb = lambda p: os.path.getsize(p) / 1e6  # noqa: E731
            typer.echo(f"wrote {target} ({mb(target):.1f} MB; the checkpoint {checkpoint} is {mb(checkpoint):.1f} MB)")
