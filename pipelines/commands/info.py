"""``seeder-data info``: what a dataset holds."""

from __future__ import annotations

import typer


def dataset_info(ds) -> dict:
    """Counts per family and split (families without a scene left out), graph-planner share, problems
    without a view (per family), per set of an imported store its problems, scenes, problems without a
    view and flagged ends, bytes per problem, unsolved and dropped problems by reason, what it cost to
    make (pure over the store)."""
    import numpy as np

    from datagen.store.dataset import SCENE_KINDS, store_bytes
    from datagen.store.splits import SPLITS
    from pipelines.checks import IMPORT_FLAGS, set_names

    cols = ds.scene_columns()
    pk = cols["kind"][ds.problem_scene]
    ps = cols["split"][ds.problem_scene]
    graph = ds["problems/graph_planner"][...]
    no_view = ds.problem_views.max(axis=1) < 0
    present = [(k, kind) for k, kind in enumerate(SCENE_KINDS) if np.any(cols["kind"] == k)]
    if "problems/label" in ds.root:  # an imported store: its own set names, and what the import flagged
        sets = set_names(ds)
        flags = {n.split("/")[1]: ds[n][...].astype(bool) for n in IMPORT_FLAGS if n in ds.root}
        def counts(mine: np.ndarray) -> dict[str, int]:  # over the problems ``mine`` (P,) bool
            return {"problems": int(np.sum(mine)), "scenes": len(np.unique(ds.problem_scene[mine])),
                    "no_view": int(np.sum(no_view & mine)), **{f: int(np.sum(v & mine)) for f, v in flags.items()}}

        # the sets' scenes may overlap (MπNet's neutral_start and neutral_goal share theirs): "all" counts once
        per_set = {**{name: counts(sets == name) for name in dict.fromkeys(sets.tolist())},
                   "all": counts(np.ones(ds.n_problems, bool))}
    else:
        per_set = None
    size = store_bytes(ds.path)
    table = {kind: {split: int(np.sum((pk == k) & (ps == s))) for s, split in enumerate(SPLITS)}
             for k, kind in present}
    scenes = {kind: {split: int(np.sum((cols["kind"] == k) & (cols["split"] == s))) for s, split in
                     enumerate(SPLITS)} for k, kind in present}
    return {"scenes": ds.n_scenes, "problems": ds.n_problems, "views": ds.n_views,
            "problems_per_kind_split": table, "scenes_per_kind_split": scenes,
            "imported": "trajectory_source" in ds.attrs,
            "graph_planner_share": float(graph.mean()) if len(graph) else 0.0,
            "problems_without_view": int(no_view.sum()),
            "problems_without_view_per_kind": {kind: int(np.sum(no_view & (pk == k))) for k, kind in present},
            "per_set": per_set,
            "bytes": size, "bytes_per_problem": size / max(ds.n_problems, 1),
            "unsolved": ds.attrs.get("counts", {}).get("unsolved", {}),
            "dropped": ds.attrs.get("counts", {}).get("dropped", {}),
            "render_backend": ds.attrs.get("render_backend"), "cost": ds.attrs.get("cost")}


def per_set_lines(per_set: dict[str, dict[str, int]]) -> list[str]:
    """An imported store's sets (and ``all``) as a table: a row per set, a column per count."""
    keys = list(per_set["all"])
    width = max(len("per set"), *map(len, per_set))
    return [f"{'per set':<{width}}" + "".join(f"  {k.replace('_', ' '):>{max(len(k), 3)}}" for k in keys)] + [
        f"{name:<{width}}" + "".join(f"  {row[k]:>{max(len(k), 3)}}" for k in keys) for name, row in per_set.items()]


def store_cost(path: str) -> dict | None:
    """The ``cost`` root attribute of the store at ``path`` (None if it has none)."""
    import zarr

    return zarr.open_group(str(path), mode="r").attrs.get("cost")


def cost_line(cost: dict | None) -> str:
    """What making a store cost, from its ``cost`` attribute (``pipelines.pack.cost_attrs``)."""
    if not cost:
        return "cost: not recorded (a store packed before costs were kept, or imported)"
    per = [f"{cost[k]:.2f} core-s per {what}" for k, what in (("per_problem", "problem"), ("per_view", "view"))
           if cost.get(k) is not None]
    return (f"cost: {cost['total_cpu_seconds']:.1f} core-s ("
            + ", ".join(f"{stage} {s:.1f}" for stage, s in cost["cpu_seconds"].items()) + ")"
            + (": " + ", ".join(per) if per else ""))


def register(app: typer.Typer) -> None:
    @app.command()
    def info(path: str = typer.Argument(..., help="dataset store"),
             as_json: bool = typer.Option(False, "--json", help="print JSON")):
        """Counts per family and split, share with graph-planner labels, bytes per problem, cost in core-seconds;
        for an imported store, per set its problems, scenes and the ends the import flagged.

        \b
        Example: seeder-data info data/dataset.zarr
        """
        import json

        from datagen.store.dataset import open_dataset
        from datagen.store.splits import SPLITS
        from pipelines.commands import cli_errors

        with cli_errors():
            d = dataset_info(open_dataset(path))
        if as_json:
            typer.echo(json.dumps(d, indent=1))
            return
        typer.echo(f"{path}: {d['scenes']} scenes, {d['problems']} problems, {d['views']} views, "
                   f"{d['bytes'] / 1e6:.1f} MB ({d['bytes_per_problem'] / 1e3:.1f} kB per problem), "
                   f"render backend {d['render_backend']}")
        typer.echo(f"{'problems (scenes)':<16}" + "".join(f"{s:>12}" for s in SPLITS))
        for kind, row in d["problems_per_kind_split"].items():
            typer.echo(f"{kind:<16}" + "".join(f"{row[s]:>7} ({d['scenes_per_kind_split'][kind][s]:>2})"
                                              for s in SPLITS))
        graph = "none (imported: no expert ran)" if d["imported"] else f"{100 * d['graph_planner_share']:.1f} %"
        typer.echo(f"graph-planner labels: {graph}; problems without a view: {d['problems_without_view']} ("
                   + ", ".join(f"{k} {n}" for k, n in d["problems_without_view_per_kind"].items()) + ")")
        if d["per_set"]:
            for line in per_set_lines(d["per_set"]):
                typer.echo(line)
            typer.echo("(collides: in ground truth; outside limits: by less than an import refuses; both kept, "
                       "and named by seeder-data validate)")
        for what, key in (("unsolved (left out)", "unsolved"), ("dropped at sampling", "dropped")):
            typer.echo(f"{what}: " + (", ".join(f"{k} {v}" for k, v in d[key].items()) or "none"))
        typer.echo(cost_line(d["cost"]))
