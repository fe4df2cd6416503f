"""Running stages and pack: which batches need work, progress, the log.

The driver decides which batches need work (missing, corrupt, or made with other code or settings), submits
them as tasks on a :class:`pipelines.executor.Executor`, and shows a progress bar per stage; pack's tasks run
on the same workers (:mod:`pipelines.pack`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

from datagen import package_version
from datagen.store.dataset import is_store
from pipelines.batches import STAGES, batch_fingerprint, batch_status, n_batches
from pipelines.config import RunConfig, save_config
from pipelines.executor import Executor, for_workers
from pipelines.pack import data_config, pack
from pipelines.workfolder import dropped_batches

log = logging.getLogger("seeder.pipeline")


@dataclass
class StageReport:
    stage: str
    total: int
    skipped: int = 0
    recomputed: list[str] = field(default_factory=list)  # "batch N: why" for corrupt/stale outputs
    seconds: float = 0.0


def setup_log(work: str) -> str:
    """Log the pipeline to ``<work>/pipeline.log`` (appending); returns its path."""
    os.makedirs(work, exist_ok=True)
    path = os.path.join(work, "pipeline.log")
    logger = logging.getLogger("seeder")
    for h in [h for h in logger.handlers if isinstance(h, logging.FileHandler)]:
        if h.baseFilename == os.path.abspath(path):
            return path
        logger.removeHandler(h)  # one work folder's log at a time
        h.close()
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    return path


def run_stage(executor: Executor, cfg: RunConfig, stage: str, progress=None) -> StageReport:
    """Bring every batch of ``stage`` up to date; skips the valid ones, reports the recomputed."""
    B = n_batches(cfg)
    rep = StageReport(stage, B)
    folder = os.path.join(cfg.work_dir, stage)
    for name in os.listdir(folder) if os.path.isdir(folder) else []:
        if ".npz.tmp-" in name:  # left by a killed writer; never renamed, so never part of the data
            os.remove(os.path.join(folder, name))
    todo = []
    for b in range(B):
        status = batch_status(cfg, stage, b)
        if status == "ok":
            rep.skipped += 1
            continue
        if status != "missing":
            rep.recomputed.append(f"batch {b}: {status}")
            log.warning("%s batch %d: %s; recomputing", stage, b, status)
        todo.append(b)
    task = progress.add_task(stage, total=B, completed=rep.skipped) if progress is not None else None
    t0 = time.perf_counter()
    for summary in executor.map(cfg, stage, todo):
        log.info("%s batch %d done in %.2f s %s", stage, summary["batch"], summary["seconds"],
                 {k: v for k, v in summary.items() if k not in ("stage", "batch", "seconds")} or "")
        if task is not None:
            progress.advance(task)
    rep.seconds = time.perf_counter() - t0
    log.info("%s: %d batches computed, %d already done, %.1f s", stage, len(todo), rep.skipped, rep.seconds)
    return rep


def make_progress():
    """A rich progress display: per stage batches done/total, rate, elapsed and ETA."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        ProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.text import Text

    class Rate(ProgressColumn):
        def render(self, task) -> Text:
            return Text(f"{task.speed:.2f} batch/s" if task.speed else "- batch/s")

    return Progress(TextColumn("{task.description:<9}"), BarColumn(), MofNCompleteColumn(), Rate(),
                    TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())


@contextlib.contextmanager
def session(cfg: RunConfig, stages: tuple[str, ...], show_progress: bool) -> Iterator[tuple]:
    """The work folder's log and saved config, an executor and a progress display for a run of ``stages``:
    yields ``(cfg as the tasks need it, executor, progress or None)``."""
    work = cfg.work_dir
    setup_log(work)
    save_config(cfg, os.path.join(work, "config.yaml"))
    log.info("run: stages %s, %d scenes in %d batches, seed %d, work %s", ",".join(stages),
             cfg.scenes.count, n_batches(cfg), cfg.seed, work)
    progress = make_progress() if show_progress else None
    with Executor(cfg.workers, cfg.scheduler) as ex, (progress or contextlib.nullcontext()):
        yield for_workers(cfg, ex), ex, progress


def run_stages(cfg: RunConfig, stages: tuple[str, ...] = STAGES, show_progress: bool = True) -> list[StageReport]:
    """Run ``stages`` in order over the work folder of ``cfg`` (its effective config saved there)."""
    with session(cfg, stages, show_progress) as (cfg, ex, progress):
        return [run_stage(ex, cfg, stage, progress) for stage in stages]


def run_pipeline(cfg: RunConfig, overwrite: bool = False, show_progress: bool = True) -> tuple[list, dict]:
    """All stages, then pack into ``cfg.out`` on the same workers. Returns the stage reports and the
    dataset counts."""
    if os.path.exists(cfg.out) and not overwrite:
        raise FileExistsError(f"{cfg.out} exists; pass --overwrite to replace it")
    with session(cfg, (*STAGES, "pack"), show_progress) as (cfg, ex, progress):
        reports = [run_stage(ex, cfg, stage, progress) for stage in STAGES]
        t0 = time.perf_counter()
        counts = pack(cfg, overwrite, ex, progress)
    log.info("pack: %s in %.1f s -> %s", counts, time.perf_counter() - t0, cfg.out)
    return reports, counts


def up_to_date(cfg: RunConfig) -> bool:
    """Whether ``cfg.out`` is a store packed with ``cfg``'s data settings by this package version while
    every batch still verifies, or was dropped after packing with the fingerprint it would have now
    (:func:`pipelines.workfolder.drop_batches`): what a rerun would rebuild unchanged."""
    if not is_store(cfg.out):
        return False
    import zarr

    attrs = zarr.open_group(str(cfg.out), mode="r").attrs
    if attrs.get("config") != data_config(cfg) or attrs.get("package_version") != package_version():
        return False
    dropped = dropped_batches(cfg.work_dir)

    def done(stage: str, b: int) -> bool:
        status = batch_status(cfg, stage, b)
        return status == "ok" or (status == "missing" and dropped.get(stage, {}).get(str(b))
                                  == batch_fingerprint(cfg, stage, b))

    return all(done(s, b) for s in STAGES for b in range(n_batches(cfg)))
