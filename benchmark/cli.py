"""``seeder-bench``: run any planner on a dataset split, score it against ground truth, report."""

from __future__ import annotations

import os

import typer

app = typer.Typer(
    name="seeder-bench",
    help="Benchmark motion planners against ground truth.\n\n"
         "Example: seeder-bench run --planner optimizer --planner-arg attempts=10 --dataset data/dataset.zarr "
         "--out results/",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _fail(msg: str) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(2)


@app.command()
def planners() -> None:
    """List the installed planners, a line each.

    Example: seeder-bench planners
    """
    from benchmark.registry import describe, installed

    for name, target in installed().items():
        typer.echo(f"{name:16s} {describe(name)}  [{target}]")


def _thresholds(translation_mm: float, orientation_deg: float):
    from benchmark.scoring import Thresholds

    return Thresholds(translation_mm, orientation_deg)


@app.command()
def run(
    planner: str = typer.Option(..., help="installed name, package.module:factory or file.py:factory"),
    dataset: str = typer.Option(..., help="dataset.zarr made by seeder-data"),
    out: str = typer.Option(..., help="output folder (results.sqlite is created or resumed there)"),
    planner_arg: list[str] = typer.Option([], help="key=value for the planner factory (Python literals)"),
    split: str = typer.Option("test", help="train | val | test | all"),
    observation: str = typer.Option("depth", help="depth (plan from the problem's views) | mesh (true primitives)"),
    views: int = typer.Option(1, help="views per problem in depth mode"),
    limit: int = typer.Option(None, help="only the first N problems of the split"),
    timeout: float = typer.Option(30.0, help="seconds per problem before the worker is killed"),
    workers: int = typer.Option(1, help="planner worker processes"),
    seed: int = typer.Option(0, help="root seed (view choice, per-problem planner seeds)"),
    translation_mm: float = typer.Option(5.0, help="success threshold δt [mm]"),
    orientation_deg: float = typer.Option(2.86, help="success threshold δr [deg]"),
    overwrite: bool = typer.Option(False, help="drop this configuration's earlier results instead of resuming"),
) -> None:
    """Plan and score every problem of a split; rerunning the same command resumes.

    Example: seeder-bench run --planner linear --dataset data/dataset.zarr --observation mesh --limit 20 --out results/
    """
    from rich.progress import Progress

    from benchmark.cases import DatasetCases
    from benchmark.registry import load_factory, parse_args
    from benchmark.runner import RunError, RunSpec
    from benchmark.runner import run as run_benchmark

    try:
        args = parse_args(planner_arg)
        load_factory(planner)  # fail here, in one line, rather than in a worker
        spec = RunSpec(planner, args, observation=observation, views=views, timeout=timeout, seed=seed,
                       thresholds=_thresholds(translation_mm, orientation_deg), dataset=dataset, split=split)
        cases = DatasetCases(dataset, split)
    except (ValueError, FileNotFoundError, ImportError, OSError) as e:
        _fail(str(e))
    n = len(cases) if limit is None else min(limit, len(cases))
    with Progress(transient=True) as bar:
        task = bar.add_task(spec.name, total=n)
        try:
            s = run_benchmark(spec, cases, out, workers=workers, limit=limit, overwrite=overwrite,
                              on_result=lambda row: bar.advance(task))
        except RunError as e:
            _fail(str(e))
    fails = ", ".join(f"{k} {v}" for k, v in sorted(s.failures.items(), key=lambda kv: -kv[1])) or "none"
    typer.echo(f"{spec.name}: {s.success}/{s.done} succeeded ({s.skipped} already done); failures: {fails}; "
               f"results in {os.path.join(out, 'results.sqlite')}")


@app.command()
def score(
    trajectories: str = typer.Option(..., help=".npz of problem, waypoints, dt [, n_waypoints, plan_time, "
                                               "total_time, solved]"),
    dataset: str = typer.Option(..., help="the dataset the problems index into"),
    out: str = typer.Option(..., help="output folder"),
    name: str = typer.Option(None, help="planner name in the results (default: the file's name)"),
    observation: str = typer.Option("depth", help="what the planner saw: depth | mesh (a label only)"),
    translation_mm: float = typer.Option(5.0, help="success threshold δt [mm]"),
    orientation_deg: float = typer.Option(2.86, help="success threshold δr [deg]"),
) -> None:
    """Score trajectories planned elsewhere, exactly as `run` scores its own.

    Example: seeder-bench score --trajectories mine.npz --dataset data/dataset.zarr --out results/
    """
    from benchmark.cases import DatasetCases
    from benchmark.offline import load_trajectories, score_file
    from benchmark.runner import RunSpec

    try:
        load_trajectories(trajectories)  # the file's problems before the dataset's
        spec = RunSpec(name or os.path.splitext(os.path.basename(trajectories))[0],
                       {"trajectories": os.path.abspath(trajectories)}, observation=observation,
                       thresholds=_thresholds(translation_mm, orientation_deg), dataset=dataset, split="all")
        added = score_file(trajectories, DatasetCases(dataset, "all"), out, spec)
    except (ValueError, FileNotFoundError, OSError) as e:
        _fail(str(e))
    typer.echo(f"{spec.name}: scored {added} trajectories into {os.path.join(out, 'results.sqlite')}")


@app.command()
def report(
    folders: list[str] = typer.Argument(..., help="result folders (each with results.sqlite)"),
    out: str = typer.Option(..., help="report folder: report.md, report.html, PNGs, merged results.sqlite"),
    overwrite: bool = typer.Option(False, help="replace an existing report"),
    reference: str = typer.Option("expert", help="planner whose plan time the others are divided into"),
) -> None:
    """Write the paper's table, plan-time ratios, splits, failure reasons and plots for result folders.

    Example: seeder-bench report results/depth results/mesh --out report/
    """
    from benchmark.report import write_report

    if os.path.exists(os.path.join(out, "report.md")) and not overwrite:
        _fail(f"{out} already holds a report (use --overwrite)")
    try:
        paths = write_report(folders, out, reference)
    except (ValueError, FileNotFoundError) as e:
        _fail(str(e))
    typer.echo("wrote " + ", ".join(paths))


def main() -> None:
    # One thread per worker: the runner parallelises over processes (see FACTS: torch on 2 cores).
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    app()
