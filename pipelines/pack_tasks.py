"""Pack's work, as tasks a worker runs: the count pass over a range of batches, the normalisation, and
whole shards of one group's arrays filled from the batch files they overlap.

:mod:`pipelines.pack` merges the count passes, creates the store and plans the shards. A
:class:`ShardTask`'s rows start on a shard boundary and end on one (or at the array's end), so no
two tasks touch one shard and each shard is encoded once, as a single writer streaming every row
would encode it.
"""

from __future__ import annotations

import os
import re
import sys
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from datagen.store.dataset import SCENE_KINDS, DatasetError, normalization, scene_split, scenes_to_columns
from datagen.store.splits import SPLITS
from datagen.world.types import T_WAYPOINTS
from pipelines.batches import STAGES, batch_scenes, load
from pipelines.config import RunConfig
from pipelines.encoding import scenes_from_batch

GROUPS = ("views", "problems", "scenes")  # in the order their shards are submitted: the depth images first


def bind_blosc_zstd() -> bool:
    """Load numcodecs' blosc (the store's compressor) with every symbol bound now, to the zstd it bundles.

    The EGL render stack puts the system libzstd into the process's global symbol scope, and a blosc
    loaded or first used after that compresses with that zstd instead: the same values, other bytes,
    so shards would differ between a worker that rendered first and one that did not. Call it when a
    process starts (the executor does, in the driver and on every worker). Returns False where blosc
    is loaded already (its symbols then bind on first use)."""
    if "numcodecs.blosc" in sys.modules:
        return False
    flags = sys.getdlopenflags()
    sys.setdlopenflags(flags | os.RTLD_NOW)
    try:
        import numcodecs.blosc  # noqa: F401
    finally:
        sys.setdlopenflags(flags)
    return True


# ----------------------------------------------------------------------------------- count pass
@dataclass
class Survey:
    """The count pass over batches ``[lo, hi)``: per batch the rows each group gets and which solved
    problems are in the train split; everything else the root attributes need. Partial surveys of
    consecutive ranges merge (:meth:`merged`) into the one of the whole folder."""

    lo: int
    rows: dict[str, list[int]] = field(default_factory=lambda: {g: [] for g in GROUPS})
    train: list[np.ndarray] = field(default_factory=list)
    pad: dict[str, int] = field(default_factory=lambda: {"K": 0, "C": 0, "G": 1})
    kinds: Counter = field(default_factory=Counter)
    unsolved: Counter = field(default_factory=Counter)
    dropped: Counter = field(default_factory=Counter)
    backends: set = field(default_factory=set)
    graph: int = 0
    cpu: Counter = field(default_factory=Counter)  # per stage, the batch files' recorded CPU seconds
    task_cpu: float = 0.0  # what the count passes themselves cost

    @classmethod
    def merged(cls, parts: list[Survey]) -> Survey:
        parts = sorted(parts, key=lambda p: p.lo)
        out = cls(lo=parts[0].lo if parts else 0)
        for p in parts:
            for g in GROUPS:
                out.rows[g] += p.rows[g]
            out.train += p.train
            out.pad = {k: max(v, p.pad[k]) for k, v in out.pad.items()}
            for mine, theirs in ((out.kinds, p.kinds), (out.unsolved, p.unsolved), (out.dropped, p.dropped),
                                 (out.cpu, p.cpu)):
                mine.update(theirs)
            out.backends |= p.backends
            out.graph += p.graph
            out.task_cpu += p.task_cpu
        return out

    def counts(self) -> dict:
        """The store's ``counts`` attribute."""
        return {"scenes": sum(self.rows["scenes"]), "problems": sum(self.rows["problems"]),
                "views": sum(self.rows["views"]), "unsolved": dict(sorted(self.unsolved.items())),
                "dropped": dict(sorted(self.dropped.items())),
                "scenes_per_kind": {k: int(self.kinds[i]) for i, k in enumerate(SCENE_KINDS)},
                "graph_planner": self.graph}


def survey(cfg: RunConfig, lo: int, hi: int) -> Survey:
    """The count pass over batches ``[lo, hi)``, reading only their small arrays."""
    cpu0 = time.process_time()
    out = Survey(lo)
    for b in range(lo, hi):
        sb = load(cfg, "scenes", b, ("index", "kind", "split", "n_cuboids", "n_cylinders"))
        pb = load(cfg, "problems", b, ("scene", "n_goal_ik", "drop_reasons", "drop_counts"))
        vb = load(cfg, "solve", b, ("solved", "reason", "graph_planner"))
        rb = load(cfg, "render", b, ("view_scene", "backend"))
        if sb["index"].tolist() != list(batch_scenes(cfg, b)):
            raise RuntimeError(f"scene batch {b} does not hold scenes {batch_scenes(cfg, b)}")
        ok = vb["solved"]
        for g, n in (("scenes", len(sb["index"])), ("problems", int(ok.sum())), ("views", len(rb["view_scene"]))):
            out.rows[g].append(n)
        out.pad = {"K": max([out.pad["K"], *sb["n_cuboids"].tolist()]),
                   "C": max([out.pad["C"], *sb["n_cylinders"].tolist()]),
                   "G": max([out.pad["G"], *pb["n_goal_ik"][ok].tolist()])}
        out.kinds.update(sb["kind"].tolist())
        out.unsolved.update(re.sub(r"\s*\(.*\)\s*$", "", r) for r in vb["reason"][~ok].tolist())
        for r, n in zip(pb["drop_reasons"].tolist(), pb["drop_counts"].tolist()):
            out.dropped[r] += int(n)
        out.backends.add(str(rb["backend"]))
        out.graph += int(vb["graph_planner"][ok].sum())
        split = dict(zip(sb["index"].tolist(), sb["split"].tolist()))
        out.train.append(np.array([split[s] == SPLITS.index("train") for s in pb["scene"][ok].tolist()], bool))
        for stage, arrays in zip(STAGES, (sb, pb, vb, rb)):
            out.cpu[stage] += float(arrays.get("__cpu_seconds__", 0.0))
    out.task_cpu = time.process_time() - cpu0
    return out


# ---------------------------------------------------------------------------------- normalisation
def running_sum(total: np.ndarray | None, rows: np.ndarray) -> np.ndarray | None:
    """``total + rows.sum(0)`` for ``rows (n, 7)``, rounded as one numpy sum over every row so far:
    numpy reduces axis 0 of a C-contiguous array row after row, so the running total enters as the
    first row. Batch by batch in order, this gives :func:`datagen.store.dataset.normalization`'s bits."""
    if len(rows) == 0:
        return total
    return (rows if total is None else np.concatenate([total[None], rows])).sum(0)


def joint_normalization(cfg: RunConfig, train: list[np.ndarray]) -> dict:
    """:func:`datagen.store.dataset.normalization` of every train trajectory, bit for bit, holding one batch at a
    time: two passes over the solve batches in order (``train[b]``: which of batch ``b``'s solved
    problems are in the train split), the sum for the mean, then the squared deviations, as numpy's
    ``mean`` and ``std`` do over the concatenation. Adds ``cpu_seconds``, what it cost."""
    cpu0 = time.process_time()

    def rows(b: int) -> np.ndarray:
        vb = load(cfg, "solve", b, ("solved", "trajectory"))
        return np.asarray(vb["trajectory"][vb["solved"]][train[b]], np.float64).reshape(-1, 7)

    total, N = None, 0
    for b in range(len(train)):
        q = rows(b)
        total, N = running_sum(total, q), N + len(q)
    if N == 0:
        return {**normalization(np.zeros((0, T_WAYPOINTS, 7))), "cpu_seconds": time.process_time() - cpu0}
    mean = total / N
    dev = None
    for b in range(len(train)):
        dev = running_sum(dev, np.square(rows(b) - mean))
    return {"joint_mean": mean.tolist(), "joint_std": np.sqrt(dev / N).tolist(),
            "n_trajectories": sum(int(t.sum()) for t in train), "cpu_seconds": time.process_time() - cpu0}


# ------------------------------------------------------------------------------------------ shards
@dataclass(frozen=True)
class ShardTask:
    """Store rows ``[start, start + sum(hi - lo))`` of ``group`` (``scenes``, ``problems`` or ``views``).

    ``parts``: ``(batch, lo, hi)`` in order, rows ``lo..hi`` of that batch's block of the group.
    ``pad``: the store's padded sizes (``K``, ``C`` for scenes; ``G`` for problems). ``view_rows``
    (problems): per part, the store row of its batch's first view."""

    group: str
    start: int
    parts: tuple[tuple[int, int, int], ...]
    pad: tuple[tuple[str, int], ...] = ()
    view_rows: tuple[int, ...] = ()

    @property
    def rows(self) -> int:
        return sum(hi - lo for _, lo, hi in self.parts)


def _scene_block(cfg: RunConfig, b: int, pad: dict) -> dict[str, np.ndarray]:
    sb = load(cfg, "scenes", b)
    cols = {f"scenes/{k}": v for k, v in scenes_to_columns(scenes_from_batch(sb), pad["K"], pad["C"]).items()}
    cols["scenes/split"] = scene_split(cfg.seed, sb["index"])
    return cols


def _problem_block(cfg: RunConfig, b: int, pad: dict, view_row: int) -> dict[str, np.ndarray]:
    """The solved problems of batch ``b``; their view rows shifted by ``view_row``, the batch's first."""
    pb, vb = load(cfg, "problems", b), load(cfg, "solve", b)
    pv = load(cfg, "render", b, ("problem_views",))["problem_views"]  # not the batch's depth images
    ok = vb["solved"]
    G = pad["G"]
    g = min(G, pb["goal_ik"].shape[1])
    goal_ik = np.zeros((int(ok.sum()), G, 7))
    goal_ik[:, :g] = pb["goal_ik"][ok][:, :g]
    return {"problems/scene": pb["scene"][ok], "problems/origin": pb["origin"][ok],
            "problems/start_q": pb["start_q"][ok], "problems/goal_pose": pb["goal_pose"][ok],
            "problems/goal_q": pb["goal_q"][ok], "problems/goal_ik": goal_ik,
            "problems/n_goal_ik": pb["n_goal_ik"][ok],
            "problems/trajectory": vb["trajectory"][ok].astype(np.float32), "problems/dt": vb["dt"][ok],
            "problems/graph_planner": vb["graph_planner"][ok], "problems/solve_time": vb["solve_time"][ok],
            "problems/iterations": vb["iterations"][ok],
            "problems/views": np.where(pv >= 0, pv + view_row, -1).astype(np.int32)}


def _view_block(cfg: RunConfig, b: int) -> dict[str, np.ndarray]:
    rb = load(cfg, "render", b)
    return {"views/scene": rb["view_scene"], "views/depth": rb["depth"], "views/K": rb["K"],
            "views/T_base_cam": rb["T_base_cam"]}


def task_columns(cfg: RunConfig, task: ShardTask) -> dict[str, np.ndarray]:
    """Every array of the task's group for its rows: ``{name: (rows, ...)}``."""
    pad = dict(task.pad)
    blocks = []
    for k, (b, lo, hi) in enumerate(task.parts):
        if task.group == "scenes":
            block = _scene_block(cfg, b, pad)
        elif task.group == "problems":
            block = _problem_block(cfg, b, pad, task.view_rows[k])
        else:
            block = _view_block(cfg, b)
        blocks.append({name: a[lo:hi] for name, a in block.items()})
    return {name: np.concatenate([blk[name] for blk in blocks]) for name in blocks[0]}


def write_task(cfg: RunConfig, target: str, task: ShardTask) -> dict:
    """Fill the task's rows of the store being built at ``target`` (a path or URL every worker sees).
    Returns ``{group, rows, cpu_seconds}``."""
    import zarr

    cpu0 = time.process_time()
    root = zarr.open_group(target, mode="r+")
    for name, data in task_columns(cfg, task).items():
        # as the store was created (DatasetWriter): every chunk written, all-zero ones too (INTEGRITY)
        arr = root[name].with_config({"write_empty_chunks": True})
        if data.shape[1:] != arr.shape[1:] or data.dtype != arr.dtype or len(data) != task.rows:
            raise DatasetError(f"{name}: block {data.dtype}{data.shape} does not match {arr.dtype}"
                               f"({task.rows}, {', '.join(map(str, arr.shape[1:]))})")
        arr[task.start:task.start + task.rows] = data
    return {"group": task.group, "rows": task.rows, "cpu_seconds": time.process_time() - cpu0}
