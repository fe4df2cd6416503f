"""``seeder-bench``: run any planner on a dataset split, score it against ground truth, report."""

from __future__ import annotations

import os

import typer

from datagen.runtime.cli_errors import fail, version_callback
from datagen.runtime.threads import one_thread_per_process
from datagen.store.splits import SPLIT_OR_ALL

app = typer.Typer(
    name="seeder-bench",
    help="Benchmark motion planners against ground truth.\n\n\b\n"
         "Example: seeder-bench run --planner optimizer --planner-arg attempts=10 --dataset data/dataset.zarr "
         "--out results/",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # click's plain help: flags shown as flags, docstring line breaks re-flowed
)


@app.callback()
def _options(version: bool = typer.Option(False, "--version", callback=version_callback, is_eager=True,
                                          help="print the version and exit")) -> None:
    pass


@app.command()
def planners() -> None:
    """List the installed planners, a line each, and under it the planner's arguments with their defaults.

    \b
    Example: seeder-bench planners
    """
    import textwrap

    from benchmark.registry import argument_text, describe, installed

    for name, target in installed().items():
        typer.echo(f"{name:16s} {describe(name)}  [{target}]")
        typer.echo(textwrap.fill(argument_text(name), width=110, initial_indent=" " * 17,
                                 subsequent_indent=" " * 17, break_on_hyphens=False))


def _recorded(out: str, spec) -> list[dict]:
    """Every row ``out``'s results hold for ``spec`` (its planner configuration in its experiment), from
    this invocation and earlier ones."""
    import json

    from benchmark.results import DB_NAME, read_entries

    def key(d: dict) -> str:
        return json.dumps(d, sort_keys=True, default=str)

    path = os.path.join(out, DB_NAME)
    return [r for e in (read_entries(path) if os.path.exists(path) else [])
            if key(e["settings"]) == key(spec.settings()) and key(e["experiment"]["setup"]) == key(spec.setup())
            for r in e["rows"]]


def _tally(rows: list[dict], note: str = "") -> str:
    """``S/N succeeded<note>; failures: reason n, ...`` over result rows."""
    fails: dict[str, int] = {}
    for r in rows:
        if r["failure"]:
            fails[r["failure"]] = fails.get(r["failure"], 0) + 1
    listed = ", ".join(f"{k} {v}" for k, v in sorted(fails.items(), key=lambda kv: -kv[1])) or "none"
    return f"{sum(bool(r['success']) for r in rows)}/{len(rows)} succeeded{note}; failures: {listed}"


def _empty_split(cases, dataset: str, split: str) -> str:
    """Why a run has nothing to do: the split has no problems, what each split holds, and why."""
    from datagen.store.splits import SPLITS

    ds = cases.dataset
    sizes = ", ".join(f"{s} {len(ds.problems_in_split(s))}" for s in SPLITS)
    imported = ds.attrs.get("config", {}).get("import")
    if imported:  # an import puts every scene in one split, the one its --split named
        why = (f"an imported store has all its scenes in the split given at import ({imported.get('split')}): "
               f"pick --split {imported.get('split')} or all")
    else:
        why = ("scenes are split 8/1/1 per block of 10, so a dataset of fewer than 10 scenes may have no val or test "
               "scene: make more scenes, or pick --split")
    return f"the {split} split of {dataset} has no problems (problems per split: {sizes}); {why}"


def _set_names(sets: str | None) -> list[str] | None:
    """``--sets a,b`` as names (None when not given); an empty name is a ValueError."""
    if sets is None:
        return None
    names = [x.strip() for x in sets.split(",")]
    if not all(names):
        raise ValueError(f"--sets must be set or family names separated by commas, got {sets!r}")
    return names


def _taken(cases, limit: int | None) -> str:
    """Which problems a run takes, in a line: how many of what, how chosen, and how many per set."""
    where = ("the store" if cases.split == "all" else f"the {cases.split} split") + \
        (f" of {', '.join(cases.sets)}" if cases.sets else "")
    ids = cases.indices[:limit]
    per = cases.per_set(ids)
    counts = ", ".join(f"{k} {v}" for k, v in per.items())
    if cases.sample is not None:
        n_families, n_sets = len(set(cases.families[cases.pool])), len(cases.per_set(cases.pool))
        over = f"{n_families} families" if cases.set_names is cases.families else \
            f"{n_families} families and {n_sets} sets" if n_families > 1 else f"{n_sets} sets"
        return (f"problems: a sample of {len(ids)} of the {len(cases.pool)} in {where}, balanced over {over} "
                f"(--seed {cases.seed}): {counts}")
    if limit is not None and limit < len(cases):
        n_sets = len(cases.per_set(cases.indices))
        noun = "families" if cases.set_names is cases.families else "sets"
        missed = f" ({len(per)} of the {n_sets} {noun}: --sample {len(ids)} balances over them)" \
            if len(per) < n_sets else ""
        return f"problems: the first {len(ids)} of the {len(cases)} in {where}, in store order: {counts}{missed}"
    return f"problems: all {len(ids)} of {where}: {counts}"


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
    limit: int = typer.Option(None, help="only the first N problems of the split, in store order (a store is "
                                         "sorted by scene: the first N are one or two sets; --sample balances)"),
    sample: int = typer.Option(None, help="N problems balanced over the scene families and within each over its "
                                          "sets (an import's set names), drawn with --seed; a larger N holds a "
                                          "smaller one"),
    sets: str = typer.Option(None, help="only these sets or families, comma-separated (e.g. cubby,tabletop)"),
    timeout: float = typer.Option(30.0, help="seconds per problem before the worker is killed"),
    workers: int = typer.Option(1, help="planner worker processes"),
    memory_limit: float = typer.Option(None, help="GiB of data memory per worker, at least 0.5; a planner past it "
                                                  "fails as 'memory' (default: no limit; a limit past what the "
                                                  "system allows is none)"),
    seed: int = typer.Option(0, help="root seed (view choice, per-problem planner seeds, the --sample)"),
    translation_mm: float = typer.Option(5.0, help="success threshold δt [mm]"),
    orientation_deg: float = typer.Option(2.86, help="success threshold δr [deg]"),
    overwrite: bool = typer.Option(False, help="drop this configuration's earlier results instead of resuming"),
    name: str = typer.Option(None, help="the configuration's name in results and reports (default: the planner "
                                        "and its arguments, absolute paths cut to file names)"),
) -> None:
    """Plan and score every problem of a split; rerunning the same command resumes.

    \b
    Example: seeder-bench run --planner linear --dataset data/dataset.zarr --observation mesh --sample 20 --out results/
    \b
    Example: seeder-bench run --planner expert --dataset mp.zarr --sets cubby,tabletop --sample 30 --seed 1
    --out results/mp
    """
    from dataclasses import replace

    from rich.progress import Progress

    from benchmark.cases import DatasetCases
    from benchmark.recording import RunSpec
    from benchmark.registry import check_args, parse_args
    from benchmark.results import ResultsError, check_folder
    from benchmark.runner import MIN_MEMORY_LIMIT, RunError
    from benchmark.runner import run as run_benchmark
    from datagen.store.dataset import DatasetError

    try:
        for flag, value, ok, want in (("--workers", workers, workers >= 1, ">= 1"), ("--seed", seed, seed >= 0, ">= 0"),
                                      ("--timeout", timeout, 0 < timeout < float("inf"), "a finite number > 0"),
                                      ("--limit", limit, limit is None or limit >= 1, ">= 1"),
                                      ("--sample", sample, sample is None or sample >= 1, ">= 1"),
                                      ("--limit", limit, limit is None or sample is None,
                                       "left out with --sample (a sample is taken whole; a smaller one is "
                                       "--sample N)"),
                                      ("--memory-limit", memory_limit, memory_limit is None
                                       or MIN_MEMORY_LIMIT / 2**30 <= memory_limit < float("inf"),
                                       f"a finite number >= {MIN_MEMORY_LIMIT / 2**30:g} (GiB: what a worker needs "
                                       "to start)")):
            if not ok:
                raise ValueError(f"{flag} must be {want}, got {value}")
        check_folder(out)
        args = parse_args(planner_arg)
        check_args(planner, args)  # fail here, in one line, rather than in a worker
        spec = RunSpec(planner, args, observation=observation, views=views, timeout=timeout, seed=seed,
                       thresholds=_thresholds(translation_mm, orientation_deg), dataset=dataset, split=split,
                       label=name or "")
        cases = DatasetCases(dataset, split, sets=_set_names(sets), sample=sample, seed=seed)
        spec = replace(spec, selection=cases.selection())  # the problems taken are the experiment's
    except (ValueError, FileNotFoundError, ImportError, OSError) as e:
        fail(str(e))
    if len(cases) == 0:
        fail(_empty_split(cases, dataset, split))
    typer.echo(_taken(cases, limit))
    n = len(cases) if limit is None else min(limit, len(cases))
    with Progress(transient=True) as bar:
        task = bar.add_task(spec.name, total=n)
        try:
            s = run_benchmark(spec, cases, out, workers=workers, limit=limit, overwrite=overwrite,
                              on_result=lambda row: bar.advance(task),
                              memory_limit=None if memory_limit is None else memory_limit * 2**30)
        except (RunError, ResultsError, DatasetError, OSError) as e:
            fail(str(e))
    chosen = {int(j) for j in cases.indices[:limit]}  # totals over the problems asked for, earlier runs included
    earlier = f" ({s.skipped} of them from an earlier run)" if s.skipped else ""
    typer.echo(f"{spec.name}: {_tally([r for r in _recorded(out, spec) if r['problem'] in chosen], earlier)}; "
               f"results in {os.path.join(out, 'results.sqlite')}")
    if s.dataset_changed:  # recorded in the session row too
        typer.echo(f"warning: the dataset {dataset} changed during this run ({s.dataset_changed}): its results may "
                   f"not be of the dataset named (a planner rewriting it?); check it with seeder-data validate --full")


def _read_runs(path: str) -> list[tuple[str, list[str], bool, str | None]]:
    """A runs file -> its entries in order, ``(planner, ["key=value", ...], takes the checkpoint, name)``.

    The file is a YAML list of ``{planner: NAME, args: {key: value}, checkpoint: true, name: LABEL}``;
    ``args``, ``checkpoint`` (default false) and ``name`` (as `run --name`) are optional. Every entry is
    checked before any runs: a ValueError names the first bad one."""
    from benchmark.registry import check_args, parse_args
    from datagen.runtime.yamlio import read_yaml

    if not os.path.isfile(path):
        raise ValueError(f"no runs file at {path}")
    doc = read_yaml(path)
    if not isinstance(doc, list) or not doc:
        raise ValueError(f"{path}: expected a non-empty YAML list of {{planner, args}} entries")
    runs = []
    for i, entry in enumerate(doc, 1):
        where = f"{path}: entry {i}"
        ok = isinstance(entry, dict) and set(entry) <= {"planner", "args", "checkpoint", "name"}
        ok = ok and isinstance(entry.get("planner"), str) and isinstance(entry.get("args") or {}, dict)
        ok = ok and isinstance(entry.get("name", ""), str)
        if not ok or not isinstance(entry.get("checkpoint", False), bool):
            raise ValueError(f"{where}: expected keys planner (a name), args (a mapping), checkpoint (true | false), "
                             f"name (text), got {entry!r}")
        pairs = [f"{k}={v!r}" for k, v in (entry.get("args") or {}).items()]  # repr: `run` parses literals back
        try:
            args = parse_args(pairs)
            check_args(entry["planner"], {**args, **({"checkpoint": ""} if entry.get("checkpoint") else {})})
        except (ValueError, OSError, ImportError) as e:
            raise ValueError(f"{where}: {e}") from None
        runs.append((entry["planner"], pairs, entry.get("checkpoint", False), entry.get("name")))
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
    limit: int = typer.Option(None, help="only the first N problems of the split, in store order (as `run`)"),
    sample: int = typer.Option(None, help="N problems balanced over the families and sets, drawn with --seed "
                                          "(as `run`)"),
    sets: str = typer.Option(None, help="only these sets or families, comma-separated (as `run`)"),
    seed: int = typer.Option(0, help="root seed (view choice, per-problem planner seeds, the --sample)"),
    workers: int = typer.Option(1, help="planner worker processes"),
) -> None:
    """Run each entry of a runs file in order, as `run` runs one; rerunning resumes.

    \b
    Example: seeder-bench run-all --runs runs/paper.yaml --dataset data/dataset.zarr --observation depth
    --out results/depth --checkpoint models/diffusion.pt --sample 50
    """
    from benchmark.registry import config_name, parse_args
    from benchmark.results import check_folder

    try:
        check_folder(out)
        entries = _read_runs(runs)
    except ValueError as e:
        fail(str(e))
    run_command = ctx.parent.command.get_command(ctx.parent, "run")
    for planner, pairs, takes_checkpoint, name in entries:
        if takes_checkpoint:
            if not checkpoint or not os.path.isfile(checkpoint):
                why = f"no checkpoint at {checkpoint}" if checkpoint else "no --checkpoint given"
                typer.echo(f"skipping {name or config_name(planner, parse_args(pairs))}: {why}")
                continue
            pairs = [f"checkpoint={checkpoint!r}", *pairs]
        # the `run` command itself, on the command line the entry stands for (its defaults for the rest)
        argv = ["--planner", planner, *(a for p in pairs for a in ("--planner-arg", p)), "--dataset", dataset,
                "--out", out, "--observation", observation, "--workers", str(workers)]
        argv += ["--name", name] if name else []
        argv += ["--seed", str(seed)] + [a for flag, v in (("--limit", limit), ("--sample", sample), ("--sets", sets))
                                         if v is not None for a in (flag, str(v))]
        with run_command.make_context("run", argv, parent=ctx) as sub:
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

    \b
    Example: seeder-bench score --trajectories mine.npz --dataset data/dataset.zarr --out results/
    """
    from benchmark.cases import DatasetCases
    from benchmark.offline import load_trajectories, score_file
    from benchmark.recording import RunSpec
    from benchmark.results import check_folder

    try:
        check_folder(out)
        load_trajectories(trajectories)  # the file's problems before the dataset's
        label = name or os.path.splitext(os.path.basename(trajectories))[0]
        spec = RunSpec(label, {"trajectories": os.path.abspath(trajectories)}, observation=observation,
                       thresholds=_thresholds(translation_mm, orientation_deg), dataset=dataset, split="all",
                       label=label)
        added = score_file(trajectories, DatasetCases(dataset, "all"), out, spec)
    except (ValueError, FileNotFoundError, OSError) as e:
        fail(str(e))
    typer.echo(f"{spec.name}: scored {added} trajectories now; {_tally(_recorded(out, spec))}; "
               f"results in {os.path.join(out, 'results.sqlite')}")


@app.command()
def report(
    folders: list[str] = typer.Argument(..., help="result folders (each with results.sqlite)"),
    out: str = typer.Option(..., help="report folder: report.md, report.html, PNGs, merged results.sqlite"),
    overwrite: bool = typer.Option(False, help="replace an existing report, or a results.sqlite in --out that is "
                                               "not a report's (kept until the new one is complete)"),
    reference: str = typer.Option("expert", help="planner whose plan time the others are divided into"),
) -> None:
    """Write the paper's table, plan-time ratios, splits, failure reasons and plots for result folders.

    \b
    Example: seeder-bench report results/depth results/mesh --out report/
    """
    from benchmark.report import distinct_folders, load_columns, write_report

    folders = distinct_folders(folders)  # a folder named twice counts once
    try:
        paths = write_report(folders, out, reference, overwrite=overwrite)
        planners = {c.setup.get("planner"): not c.setup.get("planner_args") for c in load_columns(folders)}
    except (ValueError, OSError) as e:
        fail(str(e))
    typer.echo("wrote " + ", ".join(paths))
    if not planners.get(reference):  # the ratio table compares against the reference's plain configuration
        typer.echo(f"note: no run of --reference {reference} without planner arguments in {', '.join(folders)}, "
                   f"so the report has no plan-time ratio table; planners there: {', '.join(sorted(planners))}")


def main() -> None:
    one_thread_per_process(override=False)  # the runner parallelises over processes
    app()
