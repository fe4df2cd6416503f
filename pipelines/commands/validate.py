"""``seeder-data validate``: is a store a valid dataset? Exit 0 only if it is."""

from __future__ import annotations

import typer

MAX_WARNINGS = 20  # flagged problems listed without --full


def register(app: typer.Typer) -> None:
    @app.command()
    def validate(
        path: str = typer.Argument(..., help="dataset store"),
        full: bool = typer.Option(False, "--full", help="re-check every trajectory and view, not a sample"),
        sample: int = typer.Option(64, "--sample", help="problems re-checked by ground truth and re-rendering"),
        seed: int = typer.Option(0, "--seed", help="seed of the sample"),
    ):
        """Check schema, shapes, dtypes, NaN, limits; re-check trajectories with ground truth and goal
        visibility by re-rendering (a sample, or all with --full). A problem an import kept and flagged
        (an end colliding, or slightly outside the joint limits) is a warning naming it, not invalid.

        \b
        Example: seeder-data validate data/dataset.zarr --full
        """
        import numpy as np

        from datagen.store.dataset import open_dataset
        from pipelines.checks import validate as check_all
        from pipelines.commands import cli_errors

        with cli_errors():
            ds = open_dataset(path, check=False)  # the checks below list every defect
            errors, warnings = check_all(ds, np.random.default_rng(seed), sample=None if full else sample,
                                         tol=ds.attrs.get("config", {}).get("render", {}).get("tol", 0.01))
        shown = warnings if full else warnings[:MAX_WARNINGS]
        for w in shown:
            typer.echo(f"warning: {w}", err=True)
        if len(shown) < len(warnings):
            typer.echo(f"warning: ... and {len(warnings) - len(shown)} more problems kept and flagged by the import "
                       "(--full lists them all; seeder-data info counts them per set)", err=True)
        for e in errors:
            typer.echo(e, err=True)
        if errors:
            typer.echo(f"invalid: {len(errors)} problem(s) in {path}", err=True)
            raise typer.Exit(1)
        what = "all" if full else f"a sample of {min(sample, ds.n_problems)}"
        how = "re-rendering; imported placeholder trajectories not checked" if "trajectory_source" in ds.attrs \
            else "ground truth and re-rendering"
        flagged = f"; {len(warnings)} problem(s) kept and flagged by the import (warnings above)" if warnings else ""
        typer.echo(f"valid: {ds.n_scenes} scenes, {ds.n_problems} problems, {ds.n_views} views "
                   f"({what} re-checked by {how}){flagged}")
