"""``seeder-data show``: pictures of a problem — its scene with the robot, and its depth views."""

from __future__ import annotations

import typer


def camera_title(view) -> str:
    """A depth view's camera in words, on two lines short enough for a view's title: its position and
    viewing direction in the base frame."""
    T = view.T_base_cam
    return "camera at ({:.2f}, {:.2f}, {:.2f}) m\nlooking along ({:.2f}, {:.2f}, {:.2f})".format(*T[:3, 3], *T[:3, 2])


def store_stem(path: str) -> str:
    """The name a store's pictures start with: its folder's name without ``.zarr`` / ``.work``, so the
    pictures of several stores can share a folder."""
    import os

    name = os.path.basename(os.path.normpath(path.rstrip("/")))
    for suffix in (".zarr", ".work"):
        name = name.removesuffix(suffix)
    return name or "store"


def register(app: typer.Typer) -> None:
    @app.command()
    def show(
        path: str = typer.Argument(..., help="dataset store (.zarr) or work folder"),
        problem: int = typer.Option(0, "--problem", help="problem index"),
        out: str = typer.Option("pictures", "--out", help="folder for the PNGs"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace PNGs of this problem already in OUT"),
    ):
        """Draw problem PROBLEM: the scene with the robot at start and goal and the expert trajectory, and
        each depth view that shows the goal, with the goal marked, as PNGs in OUT named after the store
        (dataset.zarr: dataset_problem_3_scene.png, dataset_problem_3_view_0.png, ...). An imported
        problem's title names its set and what the import flagged (a goal in collision).

        \b
        Example: seeder-data show data/dataset.zarr --problem 3 --out pictures
        """
        import os

        from datagen.store.dataset import check_writable
        from pipelines.commands import cli_errors

        with cli_errors():
            from datagen.store.dataset import open_dataset
            from datagen.store.picture import draw_problem
            from pipelines.workfolder import Shown
            from render.preview import depth_picture

            stem = store_stem(path)
            flags: list[str] = []
            if os.path.isfile(os.path.join(path, "config.yaml")):
                from pipelines.config import work_config
                from pipelines.workfolder import work_problem

                shown = work_problem(work_config(path), problem)
                title = f"{stem} · {shown.scene.kind} · problem {problem} · scene {shown.problem.scene} · " \
                        f"{shown.problem.origin} problem"
            else:
                from pipelines.checks import problem_flags, set_names

                ds = open_dataset(path)
                if not 0 <= problem < ds.n_problems:
                    raise ValueError(f"problem {problem} out of range [0, {ds.n_problems})")
                p = ds.problem(problem)
                shown = Shown(ds.scene(p.scene), p, ds.views_of(problem),
                              [f"views/ row {v}" for v in ds.problem_views[problem] if v >= 0],
                              ds.trajectory(problem).q)
                if "problems/label" in ds.root:  # an import: its set, its row in the file, what it flagged
                    row = f", import row {int(ds['problems/source_row'][problem])}" \
                        if "problems/source_row" in ds.root else ""
                    title = f"{stem} · set {set_names(ds)[problem]} · problem {problem}{row} · scene {p.scene}"
                    flags = problem_flags(ds, problem)
                else:
                    title = f"{stem} · {shown.scene.kind} · problem {problem} · scene {p.scene} · {p.origin} problem"
            scene_png = os.path.join(out, f"{stem}_problem_{problem}_scene.png")
            view_pngs = [os.path.join(out, f"{stem}_problem_{problem}_view_{k}.png") for k in range(len(shown.views))]
            there = [q for q in (scene_png, *view_pngs) if os.path.exists(q)]
            if there and not overwrite:
                raise FileExistsError(f"{there[0]} exists; pass --overwrite to replace it")
            check_writable(out)
            paths = [draw_problem(shown.scene, shown.problem, scene_png, extra=shown.trajectory, title=title,
                                  flags=tuple(flags))]
            n = len(shown.views)
            for k, (view, name, png) in enumerate(zip(shown.views, shown.view_names, view_pngs)):
                paths.append(depth_picture(view, shown.problem.goal_pose[None, :3], png,
                                           title=f"{stem} · problem {problem} · view {k + 1} of {n} ({name})\n"
                                                 f"{camera_title(view)}"))
        for q in paths:
            typer.echo(str(q))
        if shown.trajectory is None:
            typer.echo(f"problem {problem} has no expert trajectory (not solved, or the solve stage has not run)")
        if not shown.views:
            typer.echo(f"no kept view shows problem {problem}'s goal: only the scene picture")
