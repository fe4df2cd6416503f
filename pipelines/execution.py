"""Running stages and pack: tasks on dask (a local cluster or any ``tcp://`` scheduler), progress, log.

The driver decides which batches need work (missing, corrupt, or made with other settings), submits
them as tasks, and shows a progress bar per stage; pack's tasks run on the same workers
(:mod:`pipelines.pack`). Workers write their batch files and the store's shards themselves, so the
work folder and the store must be on a filesystem every worker sees. The same code path serves a
laptop's ``LocalCluster`` and a real cluster; ``scheduler="inline"`` runs tasks in this process.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from datagen import package_version
from datagen.dataset import is_local, is_store, local_path
from datagen.threads import one_thread_env
from pipelines.batches import STAGES, batch_fingerprint, batch_status, n_batches
from pipelines.config import RunConfig, override, save_config
from pipelines.pack import data_config, pack
from pipelines.pack_tasks import bind_blosc_zstd
from pipelines.stages import run_batch
from pipelines.workfolder import dropped_batches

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


def _bind_zstd_plugin():
    """A dask worker plugin: :func:`pipelines.pack_tasks.bind_blosc_zstd` on every worker, those that
    join later (a restarted one) included, before it runs a task."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class BindBloscZstd(WorkerPlugin):
        name = "seeder-bind-blosc-zstd"

        def setup(self, worker) -> None:
            bind_blosc_zstd()

    return BindBloscZstd()


class Executor:
    """Runs tasks (stage batches, pack shards) on dask and yields their results as they finish."""

    def __init__(self, workers: int, scheduler: str | None):
        self.workers, self.scheduler = workers, scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")
        self._stack = contextlib.ExitStack()
        self.client = None

    def __enter__(self) -> Executor:
        bind_blosc_zstd()  # inline, this process packs what it rendered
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
        self.client.register_plugin(_bind_zstd_plugin())
        return self

    def __exit__(self, *exc) -> None:
        self._stack.close()

    @property
    def remote(self) -> bool:
        """Whether tasks run on a cluster started elsewhere (workers with their own working folders)."""
        return self.scheduler not in (None, "inline")

    def map(self, cfg: RunConfig, stage: str, batches: list[int]) -> Iterator[dict]:
        """``run_batch`` of ``stage`` for each of ``batches``; their summaries as they finish."""
        return self.run([(f"{stage} batch {b}", run_batch, (cfg, stage, b)) for b in batches])

    def run(self, calls: list[tuple[str, Callable, tuple]]) -> Iterator:
        """``fn(*args)`` for each ``(label, fn, args)`` of ``calls``, as tasks; yields the results as they
        finish. A task that raises (on a cluster, twice: one retry) stops the run with a one-line
        :class:`PipelineError` naming its label, the traceback in the log; one whose worker dies is
        rerun on another by the scheduler."""
        logs = [h.baseFilename for h in logging.getLogger("seeder").handlers if isinstance(h, logging.FileHandler)]

        def failed(label: str, e: BaseException) -> PipelineError:
            return PipelineError(f"{label} failed: {type(e).__name__}: {e}"
                                 + (f" (traceback in {logs[0]})" if logs else ""))

        if self.client is None:
            for label, fn, args in calls:
                try:
                    result = fn(*args)
                except Exception as e:
                    log.error("%s failed:\n%s", label, traceback.format_exc())
                    raise failed(label, e) from None
                yield result
            return
        from distributed import as_completed

        futures = {self.client.submit(fn, *args, pure=False, retries=1,
                                      key=f"{label.replace(' ', '-')}-{time.monotonic_ns()}"): label
                   for label, fn, args in calls}
        try:
            for fut in as_completed(futures):
                if fut.status == "error":
                    e = fut.exception()
                    log.error("%s (task %s) failed:\n%s", futures[fut], fut.key,
                              "".join(traceback.format_exception(type(e), e, fut.traceback())))
                    raise failed(futures[fut], e)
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


def for_workers(cfg: RunConfig, executor: Executor) -> RunConfig:
    """``cfg`` as tasks on ``executor`` need it: for a cluster started elsewhere, the work folder and a
    local store as absolute paths (its workers would resolve relative ones in their own folders)."""
    if not executor.remote:
        return cfg
    return override(cfg, work=os.path.abspath(cfg.work_dir),
                    out=cfg.out if "://" in cfg.out else os.path.abspath(cfg.out))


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
    """Bytes on disk of a local store or folder (a path or ``file://`` URL; 0 for remote URLs)."""
    if not is_local(path):
        return 0
    path = local_path(path)
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)
