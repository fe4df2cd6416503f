"""``seeder-bench``: run any planner on a dataset split, score it against ground truth, report."""

from __future__ import annotations

import os

import typer

from datagen.cli_errors import fail
from datagen.splits import SPLIT_OR_ALL
from datagen.threads import one_thread_per_process

app = typer.Typer(
    name="seeder-bench",
    help="Benchmark motion planners against ground truth.\n\n"
         "Example: seeder-bench run --planner optimizer --planner-arg attempts=10 --dataset data/dataset.zarr "
         "--out results/",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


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
    split: str = typer.Option("test", help=" | ".join(SPLIT_OR_ALL)),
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
    from benchmark.recording import RunSpec
    from benchmark.registry import load_factory, parse_args
    from benchmark.runner import RunError
    from benchmark.runner import run as run_benchmark

    try:
        args = parse_args(planner_arg)
        load_factory(planner)  # fail here, in one line, rather than in a worker
        spec = RunSpec(planner, args, observation=observation, views=views, timeout=timeout, seed=seed,
                       thresholds=_thresholds(translation_mm, orientation_deg), dataset=dataset, split=split)
        cases = DatasetCases(dataset, split)
    except (ValueError, FileNotFoundError, ImportError, OSError) as e:
        fail(str(e))
    n = len(cases) if limit is None else min(limit, len(cases))
    with Progress(transient=True) as bar:
        task = bar.add_task(spec.name, total=n)
        try:
            s = run_benchmark(spec, cases, out, workers=workers, limit=limit, overwrite=overwrite,
                              on_result=lambda row: bar.advance(task))
        except RunError as e:
            fail(str(e))
    fails = ", ".join(f"{k} {v}" for k, v in sorted(s.failures.items(), key=lambda kv: -kv[1])) or "none"
    typer.echo(f"{spec.name}: {s.success}/{s.done} succeeded ({s.skipped} already done); failures: {fails}; "
               f"results in {os.path.join(out, 'results.sqlite')}")


def _read_runs(path: str) -> list[tuple[str, list[str], bool]]:
    """A runs file -> its entries in order, ``(planner, ["key=value", ...], takes the checkpoint)``.

    The file is a YAML list of ``{planner: NAME, args: {key: value}, checkpoint: true}``; ``args`` and
    ``checkpoint`` (default false) are optional. Every entry is checked before any runs: a ValueError
    names the first bad one."""
    import yaml

    from benchmark.registry import load_factory, parse_args

    if not os.path.isfile(path):
        raise ValueError(f"no runs file at {path}")
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ValueError(f"{path} is not valid YAML{where}: {getattr(e, 'problem', e)}") from None
    if not isinstance(doc, list) or not doc:
        raise ValueError(f"{path}: expected a non-empty YAML list of {{planner, args}} entries")
    runs = []
    for i, entry in enumerate(doc, 1):
        where = f"{path}: entry {i}"
        ok = isinstance(entry, dict) and set(entry) <= {"planner", "args", "checkpoint"}
        ok = ok and isinstance(entry.get("planner"), str) and isinstance(entry.get("args") or {}, dict)
        if not ok or not isinstance(entry.get("checkpoint", False), bool):
            raise ValueError(f"{where}: expected keys planner (a name), args (a mapping), checkpoint (true | false), "
                             f"got {entry!r}")
        pairs = [f"{k}={v!r}" for k, v in (entry.get("args") or {}).items()]  # repr: `run` parses literals back
        try:
            parse_args(pairs)
            load_factory(entry["planner"])
        except (ValueError, OSError, ImportError) as e:
            raise ValueError(f"{where}: {e}") from None
        runs.append((entry["planner"], pairs, entry.get("checkpoint", False)))
    return runs


@app.command("run-all")
def run_all(
    ctx: typer.Context,
    runs: str = typer.Option(..., help="runs file: a YAML list of {planner, args, checkpoint} entries"),
    dataset: str = typer.Option(..., help="dataset.zarr made by seeder-data"),
    out: str = typer.Option(..., help="output folder for every entry (results.sqlite is created or resumed there)"),
    observation: str = typer.Option("depth", help="depth (plan from the problem's views) | mesh (true primitives)"),
    checkpoint: str = typer.Option(None, help="model given as checkpoint= to the entries with checkpoint: true; "
                                              "those entries are skipped when the file does not exist"),
    limit: int = typer.Option(None, help="only the first N problems of the split"),
    workers: int = typer.Option(1, help="planner worker processes"),
) -> None:
    """Run each entry of a runs file in order, as `run` runs one; rerunning resumes.

    Example: seeder-bench run-all --runs runs/paper.yaml --dataset data/dataset.zarr --observation depth
    --out results/depth --checkpoint models/diffusion.pt
    """
    from benchmark.registry import config_name, parse_args

    try:
        entries = _read_runs(runs)
    except ValueError as e:
        fail(str(e))
    run_command = ctx.parent.command.get_command(ctx.parent, "run")
    for planner, pairs, takes_checkpoint in entries:
        if takes_checkpoint:
            if not checkpoint or not os.path.isfile(checkpoint):
                why = f"no checkpoint at {checkpoint}" if checkpoint else "no --checkpoint given"
                typer.echo(f"skipping {config_name(planner, parse_args(pairs))}: {why}")
                continue
            pairs = [f"checkpoint={checkpoint!r}", *pairs]
        # the `run` command itself, on the command line the entry stands for (its defaults for the rest)
        argv = ["--planner", planner, *(a for p in pairs for a in ("--planner-arg", p)), "--dataset", dataset,
                "--out", out, "--observation", observation, "--workers", str(workers)]
        with run_command.make_context("run", argv + ([] if limit is None else ["--limit", str(limit)]),
                                      parent=ctx) as sub:
            run_command.invoke(sub)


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
    from benchmark.recording import RunSpec

    try:
        load_trajectories(trajectories)  # the file's problems before the dataset's
        spec = RunSpec(name or os.path.splitext(os.path.basename(trajectories))[0],
                       {"trajectories": os.path.abspath(trajectories)}, observation=observation,
                       thresholds=_thresholds(translation_mm, orientation_deg), dataset=dataset, split="all")
        added = score_file(trajectories, DatasetCases(dataset, "all"), out, spec)
    except (ValueError, FileNotFoundError, OSError) as e:
        fail(str(e))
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
        fail(f"{out} already holds a report (use --overwrite)")
    try:
        paths = write_report(folders, out, reference)
    except (ValueError, FileNotFoundError) as e:
        fail(str(e))
    typer.echo("wrote " + ", ".join(paths))


def main() -> None:
    one_thread_per_process(override=False)  # the runner parallelises over processes
    app()
