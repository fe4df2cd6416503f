"""Running stages: batches on dask (a local cluster or any ``tcp://`` scheduler), progress, log.

The driver decides which batches need work (missing, corrupt, or made with other settings), submits
them as tasks, and shows a progress bar per stage. Workers write their batch files themselves, so
the work folder must be on a filesystem every worker sees. The same code path serves a laptop's
``LocalCluster`` and a real cluster; ``scheduler="inline"`` runs tasks in this process.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field

from datagen import package_version
from datagen.dataset import is_local, is_store, local_path
from datagen.threads import one_thread_env
from pipelines.batches import STAGES, batch_status, n_batches
from pipelines.config import RunConfig, save_config
from pipelines.pack import data_config, pack
from pipelines.stages import run_batch

log = logging.getLogger("seeder.pipeline")


class PipelineError(RuntimeError):
    """A stage that could not finish (one-line message; details in the log)."""


@dataclass
class StageReport:
    stage: str
    total: int
    skipped: int = 0
    recomputed: list[str] = field(default_factory=list)  # "batch N: why" for corrupt/stale outputs
    seconds: float = 0.0


def cluster_kwargs(workers: int) -> dict:
    """``LocalCluster`` settings for ``workers`` one-thread worker processes. The dashboard gets a free
    port on loopback only: a bare ``":0"`` binds all interfaces, showing the run to the whole network."""
    return dict(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                env=one_thread_env(), silence_logs=logging.ERROR)


class Executor:
    """Submits ``run_batch`` tasks and yields their summaries as they finish."""

    def __init__(self, workers: int, scheduler: str | None):
        self.workers, self.scheduler = workers, scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")
        self._stack = contextlib.ExitStack()
        self.client = None

    def __enter__(self) -> Executor:
        if self.scheduler == "inline":
            return self
        import dask
        from distributed import Client, LocalCluster

        if self.scheduler:
            self.client = self._stack.enter_context(Client(self.scheduler))
        else:
            # non-daemonic workers may start the solver's child process (stages: solve isolation);
            # set for this process, so workers the nanny restarts later get it too
            dask.config.set({"distributed.worker.daemon": False})
            cluster = self._stack.enter_context(LocalCluster(**cluster_kwargs(self.workers)))
            self.client = self._stack.enter_context(Client(cluster))
        return self

    def __exit__(self, *exc) -> None:
        self._stack.close()

    def map(self, cfg: RunConfig, stage: str, batches: list[int]) -> Iterator[dict]:
        if self.client is None:
            for b in batches:
                try:
                    summary = run_batch(cfg, stage, b)
                except Exception as e:
                    log.error("%s batch %d failed:\n%s", stage, b, traceback.format_exc())
                    raise PipelineError(f"{stage} batch {b} failed: {type(e).__name__}: {e} "
                                        f"(traceback in {cfg.work_dir}/pipeline.log)") from None
                yield summary
            return
        from distributed import as_completed

        futures = [self.client.submit(run_batch, cfg, stage, b, pure=False, retries=1,
                                      key=f"{stage}-{b}-{time.monotonic_ns()}") for b in batches]
        try:
            for fut in as_completed(futures):
                if fut.status == "error":
                    e = fut.exception()
                    log.error("%s task %s failed:\n%s", stage, fut.key,
                              "".join(traceback.format_exception(type(e), e, fut.traceback())))
                    raise PipelineError(f"{stage} batch failed: {type(e).__name__}: {e} "
                                        f"(traceback in {cfg.work_dir}/pipeline.log)")
                yield fut.result()
        finally:
            for f in futures:
                f.cancel()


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


def run_stages(cfg: RunConfig, stages: tuple[str, ...] = STAGES, show_progress: bool = True) -> list[StageReport]:
    """Run ``stages`` in order over the work folder of ``cfg`` (its effective config saved there)."""
    work = cfg.work_dir
    setup_log(work)
    save_config(cfg, os.path.join(work, "config.yaml"))
    log.info("run: stages %s, %d scenes in %d batches, seed %d, work %s", ",".join(stages),
             cfg.scenes.count, n_batches(cfg), cfg.seed, work)
    reports = []
    progress = make_progress() if show_progress else None
    with Executor(cfg.workers, cfg.scheduler) as ex, (progress or contextlib.nullcontext()):
        for stage in stages:
            reports.append(run_stage(ex, cfg, stage, progress))
    return reports


def run_pipeline(cfg: RunConfig, overwrite: bool = False, show_progress: bool = True) -> tuple[list, dict]:
    """All stages, then pack into ``cfg.out``. Returns the stage reports and the dataset counts."""
    if os.path.exists(cfg.out) and not overwrite:
        raise FileExistsError(f"{cfg.out} exists; pass --overwrite to replace it")
    reports = run_stages(cfg, STAGES, show_progress)
    t0 = time.perf_counter()
    counts = pack(cfg, overwrite=overwrite)
    log.info("pack: %s in %.1f s -> %s", counts, time.perf_counter() - t0, cfg.out)
    return reports, counts


def up_to_date(cfg: RunConfig) -> bool:
    """Whether ``cfg.out`` is a store packed with ``cfg``'s data settings by this package version while
    every batch still verifies: what a rerun would rebuild unchanged."""
    if not is_store(cfg.out):
        return False
    import zarr

    attrs = zarr.open_group(str(cfg.out), mode="r").attrs
    if attrs.get("config") != data_config(cfg) or attrs.get("package_version") != package_version():
        return False
    return all(batch_status(cfg, s, b) == "ok" for s in STAGES for b in range(n_batches(cfg)))


def check_writable(folder: str, store: str | None = None) -> None:
    """Create ``folder`` and the parent folder of ``store`` and prove we can write there, else a
    one-line PermissionError."""
    targets = [folder]
    if store is not None and is_local(store):
        targets.append(os.path.dirname(os.path.abspath(local_path(store))))
    for path in targets:
        if "://" in path:
            continue  # remote stores report their own errors
        try:
            os.makedirs(path, exist_ok=True)
            probe = os.path.join(path, f".write-test-{os.getpid()}")
            with open(probe, "w"):
                pass
            os.remove(probe)
        except OSError as e:
            raise PermissionError(f"cannot write to {path}: {e.strerror or e}") from None


def store_bytes(path: str) -> int:
    """Bytes on disk of a local store (0 for remote URLs)."""
    if "://" in path:
        return 0
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)
