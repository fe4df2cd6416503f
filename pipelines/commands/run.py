"""``seeder-data run``: every stage, then pack — the command behind ``make dataset``."""

from __future__ import annotations

from pathlib import Path

import typer


def summary_lines(cfg, reports, counts) -> list[str]:
    """What a run made and where, for the terminal and the log."""
    from pipelines.execution import store_bytes

    P = counts["problems"]
    size = store_bytes(cfg.out)
    lines = [f"made {counts['scenes']} scenes, {P} problems ({counts.get('graph_planner', 0)} from the graph "
             f"planner, {100 * counts.get('graph_planner', 0) / max(P, 1):.0f} %), {counts['views']} views "
             f"-> {cfg.out} ({size / 1e6:.1f} MB, {size / max(P, 1) / 1e3:.0f} kB per problem)"]
    if counts.get("unsolved"):
        lines.append("unsolved (left out): " + ", ".join(f"{k} {v}" for k, v in counts["unsolved"].items()))
    if counts.get("dropped"):
        lines.append("dropped at sampling: " + ", ".join(f"{k} {v}" for k, v in counts["dropped"].items()))
    for r in reports:
        for why in r.recomputed:
            lines.append(f"recomputed {r.stage} {why}")
    lines.append(f"work folder (batches, log): {cfg.work_dir}")
    return lines


def register(app: typer.Typer) -> None:
    @app.command()
    def run(
        config: Path = typer.Option(None, "--config", help="YAML config (see docs/pipeline.md); flags override it"),
        scenes: int = typer.Option(None, "--scenes", help="number of scenes"),
        workers: int = typer.Option(None, "--workers", help="local dask worker processes"),
        seed: int = typer.Option(None, "--seed", help="root seed"),
        out: str = typer.Option(None, "--out", help="dataset store (path or fsspec URL)"),
        work: str = typer.Option(None, "--work", help="work folder for batch outputs (default <out>.work)"),
        scheduler: str = typer.Option(None, "--scheduler", help="tcp://host:port of a dask scheduler, or inline"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing dataset"),
        quiet: bool = typer.Option(False, "--quiet", help="no progress bars"),
    ):
        """Make a dataset: scenes → problems → solve → render → pack. Resumes a killed run.

        Example: seeder-data run --scenes 32 --workers 2 --seed 0 --out data/dataset.zarr
        """
        from pipelines.commands import cli_errors
        from pipelines.config import RunConfig, load_config, override
        from pipelines.execution import check_writable, run_pipeline

        with cli_errors():
            cfg = load_config(str(config)) if config else RunConfig()
            cfg = override(cfg, **{"scenes.count": scenes, "workers": workers, "seed": seed, "out": out,
                                   "work": work, "scheduler": scheduler})
            check_writable(cfg.work_dir, cfg.out)
            reports, counts = run_pipeline(cfg, overwrite=overwrite, show_progress=not quiet)
            for line in summary_lines(cfg, reports, counts):
                typer.echo(line)
