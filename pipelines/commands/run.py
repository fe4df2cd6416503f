"""``seeder-data run``: every stage, then pack — the command behind ``make dataset``."""

from __future__ import annotations

from pathlib import Path

import typer


def split_line(seed: int, n_scenes: int) -> str:
    """Scenes per split, and a warning where a split is empty (the benchmark runs on the test split)."""
    import numpy as np

    from datagen.store.dataset import scene_split
    from datagen.store.splits import SPLITS

    n = np.bincount(scene_split(seed, np.arange(n_scenes)), minlength=len(SPLITS))
    empty = [s for s, k in zip(SPLITS, n) if k == 0]
    return ("scenes per split: " + ", ".join(f"{s} {k}" for s, k in zip(SPLITS, n))
            + (f" — no {' or '.join(empty)} scene: splits are 8/1/1 per block of 10 scenes" if empty else ""))


def summary_lines(cfg, reports, counts, freed: int | None = None) -> list[str]:
    """What a run made and where, for the terminal and the log; ``freed``: bytes of the batch files
    dropped after packing (None: kept, ``--keep-work``)."""
    from datagen.store.dataset import is_store, store_bytes
    from pipelines.commands.info import cost_line, store_cost
    from pipelines.workfolder import DROPPED_STAGES

    P = counts["problems"]
    size = store_bytes(cfg.out)
    lines = [f"made {counts['scenes']} scenes, {P} problems ({counts.get('graph_planner', 0)} from the graph "
             f"planner, {100 * counts.get('graph_planner', 0) / max(P, 1):.0f} %), {counts['views']} views "
             f"-> {cfg.out} ({size / 1e6:.1f} MB, {size / max(P, 1) / 1e3:.0f} kB per problem)"]
    if counts.get("unsolved"):
        lines.append("unsolved (left out): " + ", ".join(f"{k} {v}" for k, v in counts["unsolved"].items()))
    if counts.get("dropped"):
        lines.append("dropped at sampling: " + ", ".join(f"{k} {v}" for k, v in counts["dropped"].items()))
    lines.append(split_line(cfg.seed, counts["scenes"]))
    for r in reports:
        for why in r.recomputed:
            lines.append(f"recomputed {r.stage} {why}")
    if is_store(cfg.out):
        lines.append(cost_line(store_cost(cfg.out)))
    work = f"work folder (batches, log): {cfg.work_dir} ({store_bytes(cfg.work_dir) / 1e6:.1f} MB"
    lines.append(work + (")" if freed is None else f"; dropped the {', '.join(DROPPED_STAGES)} batches, "
                         f"{freed / 1e6:.1f} MB: --keep-work keeps them)"))
    return lines


def register(app: typer.Typer) -> None:
    from pipelines.commands import SCHEDULER_HELP
    from pipelines.config import RunConfig

    d = RunConfig()  # the flags' defaults are the config's: say them

    @app.command()
    def run(
        config: Path = typer.Option(None, "--config", help="YAML config (see docs/pipeline.md; default: the work "
                                    "folder's saved config.yaml, else defaults); flags override it"),
        scenes: int = typer.Option(None, "--scenes", help=f"number of scenes (the config's scenes.count, else "
                                   f"{d.scenes.count})"),
        workers: int = typer.Option(None, "--workers", help=f"local dask worker processes (the config's, else "
                                    f"{d.workers})"),
        seed: int = typer.Option(None, "--seed", help=f"root seed (the config's, else {d.seed})"),
        out: str = typer.Option(None, "--out", help=f"dataset store, a path or fsspec URL (the config's, else "
                                f"{d.out})"),
        work: str = typer.Option(None, "--work", help="work folder for batch outputs (the config's, else "
                                 "<out without .zarr>.work)"),
        scheduler: str = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing dataset"),
        keep_work: bool = typer.Option(False, "--keep-work", help="keep every batch file after packing (default: "
                                       "drop the render batches, the depth images the store now holds; a "
                                       "longer run then re-renders the old scenes)"),
        quiet: bool = typer.Option(False, "--quiet", help="no progress bars"),
    ):
        """Make a dataset: scenes → problems → solve → render → pack. Resumes a killed run.

        \b
        Example: seeder-data run --scenes 32 --workers 2 --seed 0 --out data/dataset.zarr
        """
        from datagen.store.dataset import check_store_path, check_target, check_writable
        from pipelines.commands import cli_errors
        from pipelines.config import run_config
        from pipelines.execution import run_pipeline, up_to_date
        from pipelines.workfolder import drop_batches

        with cli_errors():
            if out is not None:
                check_store_path(out)  # '' would be the working folder, after the whole pipeline ran
            cfg = run_config(str(config) if config else None, overwrite, **{
                "scenes.count": scenes, "workers": workers, "seed": seed, "out": out, "work": work,
                "scheduler": scheduler})
            if not overwrite and up_to_date(cfg):  # the documented no-op rerun
                typer.echo(f"{cfg.out} is up to date with these settings; nothing to do (--overwrite rebuilds it)")
                return
            check_target(cfg.out, overwrite)  # before hours of work, not only when packing
            check_writable(cfg.work_dir, cfg.out)
            reports, counts = run_pipeline(cfg, overwrite=overwrite, show_progress=not quiet)
            freed = None if keep_work else drop_batches(cfg)
            for line in summary_lines(cfg, reports, counts, freed):
                typer.echo(line)
