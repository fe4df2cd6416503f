"""Tasks on dask: a local cluster or any ``tcp://`` scheduler, the same code path for both;
``scheduler="inline"`` runs tasks in this process. Workers write their batch files and the store's shards
themselves, so the work folder and the store must be on a filesystem every worker sees.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
import traceback
from collections.abc import Callable, Iterator

from datagen.runtime.threads import one_thread_env
from pipelines.config import RunConfig, override
from pipelines.pack_tasks import bind_blosc_zstd
from pipelines.stages import run_batch

log = logging.getLogger("seeder.pipeline")


class PipelineError(RuntimeError):
    """A stage that could not finish (one-line message; details in the log)."""


SCHEDULER_CONNECT_S = 30  # how long to try a --scheduler address before giving up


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
            try:
                client = Client(self.scheduler, timeout=SCHEDULER_CONNECT_S)
            except (OSError, TimeoutError, ValueError, TypeError) as e:  # closed port, unknown host, bad address
                why = (str(e).strip().splitlines() or [type(e).__name__])[0]
                raise PipelineError(f"cannot reach the dask scheduler {self.scheduler} ({why}): start one "
                                    "(`dask scheduler`), or leave out --scheduler for a local cluster") from None
            self.client = self._stack.enter_context(client)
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


def for_workers(cfg: RunConfig, executor: Executor) -> RunConfig:
    """``cfg`` as tasks on ``executor`` need it: for a cluster started elsewhere, the work folder and a
    local store as absolute paths (its workers would resolve relative ones in their own folders)."""
    if not executor.remote:
        return cfg
    return override(cfg, work=os.path.abspath(cfg.work_dir),
                    out=cfg.out if "://" in cfg.out else os.path.abspath(cfg.out))
