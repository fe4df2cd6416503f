"""``seeder-data problems``: the problems stage alone, over a work folder made by the earlier stages."""

from __future__ import annotations

import typer

from pipelines.commands import SCHEDULER_HELP, WORKERS_HELP


def register(app: typer.Typer) -> None:
    @app.command()
    def problems(
        work: str = typer.Option(..., "--work", help="work folder (made by seeder-data scenes)"),
        n: int = typer.Option(None, "--n", help="N: 3N problems per scene"),
        workers: int = typer.Option(None, "--workers", help=WORKERS_HELP),
        scheduler: str = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    ):
        """Sample 3N problems per scene with collision-free IK.

        \b
        Example: seeder-data problems --work data/work
        """
        from pipelines.commands import cli_errors
        from pipelines.config import work_config
        from pipelines.execution import run_stages

        with cli_errors():
            cfg = work_config(work, **{"problems.n": n, "workers": workers, "scheduler": scheduler})
            reports = run_stages(cfg, ("problems",))
            for why in reports[0].recomputed:
                typer.echo(f"recomputed problems {why}")
