"""Pack: a work folder's finished batches into the zarr dataset store, by tasks on the cluster.

Three rounds of tasks (:mod:`pipelines.pack_tasks`): a count pass over ranges of batches, reading
only their small arrays (npz members load lazily: never the depth images); then, once this process
has merged the counts and created the store's arrays and root attributes
(:class:`datagen.store.dataset.DatasetWriter`), one task per shard of each group, which reads the batches
the shard overlaps and writes its rows, beside one task that streams the normalisation. This process
holds per-batch counts, never the data, whatever the dataset's size.
"""

from __future__ import annotations

import time

import numpy as np

from datagen import package_version
from datagen.store.dataset import SCHEMA, VERSION, DatasetWriter, robot_attrs
from pipelines.batches import STAGES, existing_batch, n_batches
from pipelines.config import EXECUTION_KEYS, RunConfig, to_dict
from pipelines.executor import Executor, for_workers
from pipelines.pack_tasks import GROUPS, ShardTask, Survey, joint_normalization, survey, write_task

SURVEY_BATCHES = 64  # batches per count-pass task: a fraction of a second each


class ShardedWriter(DatasetWriter):
    """A :class:`DatasetWriter` whose rows other processes write, whole shards each (pack tasks): this
    one creates the arrays and root attributes, then renames the store into place."""

    @property
    def target(self) -> str:
        """Where the store is being built: the temporary local folder, or the URL itself."""
        return self._tmp or self.path

    def shard_rows(self, group: str) -> int:
        """Rows per shard of ``group`` (one layout for all of a group's arrays)."""
        (rows,) = {a.shards[0] for n, a in self._arrays.items() if n.startswith(group + "/")}
        return rows

    def close(self) -> str:
        """Consolidate and rename; the caller has checked that the tasks wrote every row."""
        self._written = {n: a.shape[0] for n, a in self._arrays.items()}
        return super().close()


def shard_tasks(sv: Survey, writer: ShardedWriter) -> list[ShardTask]:
    """One task per shard of each group, with the rows of the batches it overlaps."""
    offsets = {g: np.concatenate([[0], np.cumsum(sv.rows[g], dtype=np.int64)]) for g in GROUPS}
    pads = {"scenes": (("K", sv.pad["K"]), ("C", sv.pad["C"])), "problems": (("G", sv.pad["G"]),), "views": ()}
    out = []
    for g in GROUPS:
        off, step = offsets[g], writer.shard_rows(g)
        for r0 in range(0, int(off[-1]), step):
            r1 = min(r0 + step, int(off[-1]))
            bs = [b for b in range(int(np.searchsorted(off, r0, "right")) - 1, int(np.searchsorted(off, r1)))
                  if off[b + 1] > off[b]]
            parts = tuple((b, max(r0, int(off[b])) - int(off[b]), min(r1, int(off[b + 1])) - int(off[b])) for b in bs)
            views = tuple(int(offsets["views"][b]) for b in bs) if g == "problems" else ()
            out.append(ShardTask(g, r0, parts, pads[g], views))
    return out


def pack(cfg: RunConfig, overwrite: bool = False, executor=None, progress=None) -> dict:
    """Build the zarr store at ``cfg.out`` from the finished batches; returns the ``counts`` attribute.

    ``executor``: a :class:`pipelines.executor.Executor` whose workers run the tasks (default: one of
    ``cfg.workers`` local workers, or ``cfg.scheduler``; it must see the work folder and the store at
    the same paths); ``progress``: a rich progress display. The root attribute ``cost`` records the
    CPU seconds of every stage (the batch files' own figures) and of this pack (this process and its
    tasks), in all and per stored problem and view."""

    if executor is None:
        with Executor(cfg.workers, cfg.scheduler) as ex:
            return pack(for_workers(cfg, ex), overwrite, ex, progress)
    mark = time.process_time()
    B = n_batches(cfg)
    for stage in STAGES:  # in one line before any task: which stage to run first
        for b in range(B):
            existing_batch(cfg, stage, b)
    ranges = [(lo, min(lo + SURVEY_BATCHES, B)) for lo in range(0, B, SURVEY_BATCHES)]
    bar = progress.add_task("pack", total=len(ranges)) if progress is not None else None
    calls = [(f"pack count pass batches {lo}-{hi - 1}", survey, (cfg, lo, hi)) for lo, hi in ranges]
    cpu = time.process_time() - mark  # this process's, tasks' added as they end (inline, they run here)
    parts = []
    for part in executor.run(calls):
        parts.append(part)
        if bar is not None:
            progress.advance(bar)
    mark = time.process_time()
    sv = Survey.merged(parts)
    cpu += sv.task_cpu
    counts = sv.counts()
    attrs = {"schema": SCHEMA, "version": VERSION, "robot": robot_attrs(), "config": data_config(cfg),
             "seed": cfg.seed, "package_version": package_version(), "counts": counts,
             "render_backend": "+".join(sorted(sv.backends))}
    res = cfg.render.resolution
    writer = ShardedWriter(cfg.out, {g: counts[g] for g in GROUPS}, {**sv.pad, "M": cfg.render.max_views, "H": res,
                                                                     "W": res}, attrs, layout=cfg.pack,
                           overwrite=overwrite)
    try:
        shards = shard_tasks(sv, writer)
        calls = [("pack normalisation", joint_normalization, (cfg, sv.train))]  # serial: first, beside the shards
        calls += [(f"pack {t.group} rows {t.start}-{t.start + t.rows - 1}", write_task, (cfg, writer.target, t))
                  for t in shards]
        if bar is not None:
            progress.update(bar, total=len(ranges) + len(calls))
        written, norm = dict.fromkeys(GROUPS, 0), None
        cpu += time.process_time() - mark
        for done in executor.run(calls):
            cpu += done.pop("cpu_seconds")
            if "group" in done:
                written[done["group"]] += done["rows"]
            else:
                norm = done
            if bar is not None:
                progress.advance(bar)
        mark = time.process_time()
        if any(written[g] != counts[g] for g in GROUPS):  # a task that returned without writing: a bug
            raise RuntimeError(f"pack tasks wrote {written} rows, expected {counts}")
        writer.root.attrs.update({"normalization": norm,
                                  "cost": cost_attrs(dict(sv.cpu), cpu + time.process_time() - mark, counts)})
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return counts


def cost_attrs(stage_cpu: dict[str, float], pack_cpu: float, counts: dict) -> dict:
    """The ``cost`` root attribute: core-seconds per stage (``pack`` included), in all, and that total per
    stored problem and per view (None where there are none)."""
    cpu = {**{k: round(v, 3) for k, v in stage_cpu.items()}, "pack": round(pack_cpu, 3)}
    total = sum(cpu.values())
    return {"cpu_seconds": cpu, "total_cpu_seconds": round(total, 3),
            "per_problem": total / counts["problems"] if counts["problems"] else None,
            "per_view": total / counts["views"] if counts["views"] else None}


def data_config(cfg: RunConfig) -> dict:
    """The settings that make the data (not how it was run): the store's ``config`` attribute."""
    return {k: v for k, v in to_dict(cfg).items() if k not in EXECUTION_KEYS}
