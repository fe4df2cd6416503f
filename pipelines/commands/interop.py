"""``seeder-data import`` / ``seeder-data export``: MπNet HDF5, robometrics YAML and MoveIt YAML in and out."""

from __future__ import annotations

import typer

from datagen.store.splits import SPLIT_OR_ALL, SPLITS

SOLUTIONS_HELP = "MπNet solution dataset: global_solutions | hybrid_solutions"
IMPORT_SPLIT_HELP = "split of every imported scene: " + " | ".join(SPLITS)
EXPORT_SPLIT_HELP = " | ".join(SPLIT_OR_ALL)


def _import_app() -> typer.Typer:
    app = typer.Typer(help="Import a problem set from another tool as a dataset store (benchmark sets: "
                      "split test).\n\n\b\n"
                      "Example: seeder-data import robometrics mpinets.yaml --out data/mpinets.zarr",
                      no_args_is_help=True)

    def run(fmt: str, file: str, out: str, solutions: str, split: str, seed: int, overwrite: bool) -> None:
        import os

        from datagen.store.dataset import check_writable
        from pipelines.commands import cli_errors
        from pipelines.execution import make_progress
        from pipelines.interop import import_set

        with cli_errors():
            check_writable(os.path.dirname(os.path.abspath(out)))
            with make_progress() as bar:
                task = bar.add_task("render", total=None)
                summary = import_set(fmt, file, out, solutions=solutions, split=split, seed=seed,
                                     overwrite=overwrite,
                                     progress=lambda done, total: bar.update(task, completed=done, total=total))
        for line in summary.lines():
            typer.echo(line)

    @app.command("mpinets")
    def mpinets(
        file: str = typer.Argument(..., help="MπNet HDF5 file"),
        out: str = typer.Option(..., "--out", help="dataset store to write (.zarr)"),
        solutions: str = typer.Option("global_solutions", "--solutions", help=SOLUTIONS_HELP),
        split: str = typer.Option("test", "--split", help=IMPORT_SPLIT_HELP),
        seed: int = typer.Option(0, "--seed", help="seed of the camera poses"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing store"),
    ):
        """Rows with identical obstacles become one scene; start = first row, goal = FK of the last row
        (right_gripper in the file, panda_hand in the store).

        \b
        Example: seeder-data import mpinets val.hdf5 --out data/mpinets_val.zarr --solutions hybrid_solutions
        """
        run("mpinets", file, out, solutions, split, seed, overwrite)

    @app.command("robometrics")
    def robometrics(
        file: str = typer.Argument(..., help="robometrics / cuRobo / VAMP YAML problem sets"),
        out: str = typer.Option(..., "--out", help="dataset store to write (.zarr)"),
        split: str = typer.Option("test", "--split", help=IMPORT_SPLIT_HELP),
        seed: int = typer.Option(0, "--seed", help="seed of the camera poses (and IK where goal_ik is empty)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing store"),
    ):
        """Each set's problems with their obstacles; the set name is kept as the problem's label.

        \b
        Example: seeder-data import robometrics motion_benchmaker.yaml --out data/mbm.zarr
        """
        run("robometrics", file, out, "global_solutions", split, seed, overwrite)

    @app.command("moveit")
    def moveit(
        path: str = typer.Argument(..., help="folder of sceneNNNN.yaml / requestNNNN.yaml pairs, a folder of "
                                   "such folders, or a .tar.bz2 of them (MotionBenchMaker)"),
        out: str = typer.Option(..., "--out", help="dataset store to write (.zarr)"),
        split: str = typer.Option("test", "--split", help=IMPORT_SPLIT_HELP),
        seed: int = typer.Option(0, "--seed", help="seed of the camera poses"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing store"),
    ):
        """MoveIt planning scenes with joint-goal motion plan requests; the set (folder) name is kept as the
        problem's label, the goal pose is FK of the goal configuration.

        \b
        Example: seeder-data import moveit problems.tar.bz2 --out data/mbm.zarr
        """
        run("moveit", path, out, "global_solutions", split, seed, overwrite)

    return app


def _export_app() -> typer.Typer:
    app = typer.Typer(help="Write a dataset's problems in another tool's format.\n\n\b\n"
                      "Example: seeder-data export robometrics data/dataset.zarr --out problems.yaml",
                      no_args_is_help=True)

    def run(fmt: str, dataset: str, out: str, split: str, overwrite: bool, **kw) -> None:
        from pipelines.commands import cli_errors
        from pipelines.interop import export_set

        with cli_errors():
            n = export_set(dataset, fmt, out, split=split, overwrite=overwrite, **kw)
        typer.echo(f"{n} problems -> {out}")

    @app.command("mpinets")
    def mpinets(
        dataset: str = typer.Argument(..., help="dataset store"),
        out: str = typer.Option(..., "--out", help="HDF5 file to write"),
        solutions: str = typer.Option("global_solutions", "--solutions", help=SOLUTIONS_HELP),
        split: str = typer.Option("all", "--split", help=EXPORT_SPLIT_HELP),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing file"),
    ):
        """Problems with their trajectories resampled to MπNet's 50 steps; goals in right_gripper.

        \b
        Example: seeder-data export mpinets data/dataset.zarr --out data/seeder.hdf5 --split test
        """
        run("mpinets", dataset, out, split, overwrite, solutions=solutions)

    @app.command("robometrics")
    def robometrics(
        dataset: str = typer.Argument(..., help="dataset store"),
        out: str = typer.Option(..., "--out", help="YAML file to write"),
        frame: str = typer.Option("right_gripper", "--frame", help="goal frame: right_gripper | panda_hand"),
        split: str = typer.Option("all", "--split", help=EXPORT_SPLIT_HELP),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing file"),
    ):
        """Problems grouped into sets by label (an imported set's name, else the scene kind).

        \b
        Example: seeder-data export robometrics data/dataset.zarr --out problems.yaml --frame panda_hand
        """
        run("robometrics", dataset, out, split, overwrite, frame=frame)

    @app.command("moveit")
    def moveit(
        dataset: str = typer.Argument(..., help="dataset store"),
        out: str = typer.Option(..., "--out", help="folder to write"),
        split: str = typer.Option("all", "--split", help=EXPORT_SPLIT_HELP),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing export folder"),
    ):
        """sceneNNNN.yaml + requestNNNN.yaml per problem (joint goal = goal_q), a folder per label of an
        imported store, else all in the --out folder.

        \b
        Example: seeder-data export moveit data/mbm.zarr --out mbm_problems
        """
        run("moveit", dataset, out, split, overwrite)

    return app


def register(app: typer.Typer) -> None:
    app.add_typer(_import_app(), name="import")
    app.add_typer(_export_app(), name="export")
