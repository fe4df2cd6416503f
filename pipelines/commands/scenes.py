"""``seeder-data scenes``: the first stage alone, into a work folder."""

from __future__ import annotations

import typer

from pipelines.commands import SCHEDULER_HELP, WORKERS_HELP


def register(app: typer.Typer) -> None:
    @app.command()
    def scenes(
        count: int = typer.Option(None, "--count", help="number of scenes"),
        kinds: str = typer.Option(None, "--kinds", help="comma-separated families, e.g. cubby,tabletop"),
        seed: int = typer.Option(None, "--seed", help="root seed"),
        out: str = typer.Option(..., "--out", "--work", help="work folder"),
        workers: int = typer.Option(None, "--workers", help=WORKERS_HELP),
        scheduler: str = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    ):
        """Generate scenes (batches of .npz) into a work folder.

        \b
        Example: seeder-data scenes --count 8 --kinds cubby,tabletop --seed 0 --out data/work
        """
        from datagen.store.dataset import check_writable
        from pipelines.commands import cli_errors
        from pipelines.execution import run_stages

        with cli_errors():
            from pipelines.config import work_config

            cfg = work_config(out, new=True, **{"scenes.count": count, "scenes.kinds": kinds, "seed": seed,
                                      "workers": workers, "scheduler": scheduler})
            check_writable(out)  # after the config is known good: bad input writes nothing
            run_stages(cfg, ("scenes",))
            typer.echo(f"{cfg.scenes.count} scenes in {out}/scenes")
