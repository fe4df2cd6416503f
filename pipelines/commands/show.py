"""``seeder-data show``: pictures of a problem — its scene with the robot, and its depth views."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def show(
        path: str = typer.Argument(..., help="dataset store (.zarr) or work folder"),
        problem: int = typer.Option(0, "--problem", help="problem index"),
        out: str = typer.Option("pictures", "--out", help="folder for the PNGs"),
    ):
        """Draw problem PROBLEM: the scene with the robot at start and goal, and each depth view with
        the goal marked, as PNGs in OUT.

        Example: seeder-data show data/dataset.zarr --problem 3 --out pictures
        """
        import os

        from pipelines.commands import cli_errors
        from pipelines.execution import check_writable

        with cli_errors():
            from datagen.dataset import open_dataset
            from datagen.picture import draw_problem
            from render.preview import depth_picture

            if os.path.isfile(os.path.join(path, "config.yaml")):
                from pipelines.config import work_config
                from pipelines.workfolder import work_problem

                scene, prob, views = work_problem(work_config(path), problem)
            else:
                ds = open_dataset(path)
                if not 0 <= problem < ds.n_problems:
                    raise ValueError(f"problem {problem} out of range [0, {ds.n_problems})")
                scene, prob, views = ds.scene(ds.problem(problem).scene), ds.problem(problem), ds.views_of(problem)
            check_writable(out)
            paths = [draw_problem(scene, prob, os.path.join(out, f"problem_{problem}_scene.png"))]
            for k, view in enumerate(views):
                paths.append(depth_picture(view, prob.goal_pose[None, :3],
                                           os.path.join(out, f"problem_{problem}_view_{k}.png")))
        for p in paths:
            typer.echo(str(p))
