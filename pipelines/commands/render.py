"""``seeder-data render``: the render stage alone, over a work folder made by the earlier stages."""

from __future__ import annotations

import typer

from pipelines.commands import SCHEDULER_HELP, WORKERS_HELP


def register(app: typer.Typer) -> None:
    @app.command()
    def render(
        work: str = typer.Option(..., "--work", help="work folder (made by seeder-data scenes)"),
        resolution: int = typer.Option(None, "--resolution", help="image size in pixels"),
        workers: int = typer.Option(None, "--workers", help=WORKERS_HELP),
        scheduler: str = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    ):
        """Render depth views and keep those that show the goals.

        \b
        Example: seeder-data render --work data/work
        """
        from pipelines.commands import cli_errors
        from pipelines.config import work_config
        from pipelines.execution import run_stages

        with cli_errors():
            cfg = work_config(work, **{"render.resolution": resolution, "workers": workers, "scheduler": scheduler})
            reports = run_stages(cfg, ("render",))
            for why in reports[0].recomputed:
                typer.echo(f"recomputed render {why}")
