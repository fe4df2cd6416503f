"""``seeder-data solve``: the solve stage alone, over a work folder made by the earlier stages."""

from __future__ import annotations

import typer

from pipelines.commands import SCHEDULER_HELP, WORKERS_HELP


def register(app: typer.Typer) -> None:
    @app.command()
    def solve(
        work: str = typer.Option(..., "--work", help="work folder (made by seeder-data scenes)"),
        workers: int = typer.Option(None, "--workers", help=WORKERS_HELP),
        scheduler: str = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    ):
        """Solve every problem with the expert (optimizer, BIT* fallback), accepted by ground truth.

        \b
        Example: seeder-data solve --work data/work
        """
        from pipelines.commands import cli_errors
        from pipelines.config import work_config
        from pipelines.execution import run_stages

        with cli_errors():
            cfg = work_config(work, **{"workers": workers, "scheduler": scheduler})
            reports = run_stages(cfg, ("solve",))
            for why in reports[0].recomputed:
                typer.echo(f"recomputed solve {why}")
