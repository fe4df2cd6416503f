"""``seeder-data stats``: per family, obstacle counts, extents, problems by origin and without a view, drop
reasons."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def stats(path: str = typer.Argument(..., help="work folder or dataset store (.zarr)"),
              as_json: bool = typer.Option(False, "--json", help="print JSON")):
        """Summarise scenes and problems per family. A work folder has every sampled problem and the
        drops per scene; a dataset has the solved problems (drops only as totals).

        \b
        Example: seeder-data stats data/dataset.work
        """
        import json
        import os

        from datagen.store.stats import columns, summarize
        from pipelines.commands import cli_errors

        with cli_errors():
            if os.path.isfile(os.path.join(path, "config.yaml")):
                from pipelines.batches import batch_status
                from pipelines.config import work_config
                from pipelines.workfolder import work_contents

                cfg = work_config(path)
                scenes, problems, drops = work_contents(cfg)
                if not scenes:  # e.g. batches made by other code: say so rather than "nothing there"
                    raise FileNotFoundError(f"{path}: no finished scene batches (batch 0: "
                                            f"{batch_status(cfg, 'scenes', 0)})")
                table = summarize(scenes, problems, drops)
            else:
                from datagen.store.dataset import open_dataset
                from datagen.store.stats import FLAGS
                from pipelines.checks import set_names

                ds = open_dataset(path)
                counts = ds.attrs.get("counts", {})
                imported = "problems/label" in ds.root  # sets and flags instead of origins and drops
                # a store keeps no target regions, and its drops as totals only (root attribute counts)
                table = summarize([ds.scene(i) for i in range(ds.n_scenes)],
                                  [ds.problem(j) for j in range(ds.n_problems)],
                                  drop_totals=counts.get("dropped", {}), has_targets=False,
                                  no_view=ds.problem_views.max(axis=1) < 0,
                                  sets=set_names(ds) if imported else None,
                                  flags={f: ds[f"problems/{f}"][...] for f in FLAGS if f"problems/{f}" in ds.root})
                unsolved = counts.get("unsolved", {})
        if as_json:
            typer.echo(json.dumps(table, indent=1))
            return
        kinds = list(table)
        rows = columns("sets" in table["all"])
        width = max(map(len, rows)) + 2
        typer.echo(f"{'':<{width}}" + "".join(f"{k:>14}" for k in kinds))
        for col in rows:
            typer.echo(f"{col:<{width}}" + "".join(f"{'n/a':>14}" if table[k][col] is None
                                                   else f"{table[k][col]:>14.3g}" for k in kinds))
        if "sets" in table["all"]:
            typer.echo("an imported store: its problems are the file's own (no origins, no drops); flagged: kept "
                       "with an end colliding or slightly outside the limits (seeder-data info gives them per set)")
        elif not os.path.isfile(os.path.join(path, "config.yaml")):
            typer.echo("n/a: not kept in a dataset store (drops as totals only; the work folder has them per "
                       "scene); unsolved (left out): " + (", ".join(f"{k} {v}" for k, v in unsolved.items())
                                                          or "none"))
        else:
            typer.echo("n/a: problems_no_view is counted in the dataset store (a work folder's problems are "
                       "not all solved and rendered)")
