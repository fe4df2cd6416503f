"""Training samples from a dataset: whole shards in order, shuffled in a buffer.

Random single-item reads from a sharded store cost milliseconds each (every read decodes an inner
chunk), so the loader walks the ``views/`` shards — the bulk of the bytes — one whole shard at a
time, in an order shuffled per epoch, reads the contiguous block of problems those views belong
to, and shuffles the (problem, view) samples through a buffer. One sample per (problem, kept view).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator

import numpy as np

from datagen.store.dataset import depth_from_mm, open_dataset
from datagen.store.splits import SPLITS

PROBLEM_FIELDS = ("start_q", "goal_pose", "trajectory", "dt", "graph_planner")


class ShardLoader:
    """Iterable over the samples of ``split``; each ``iter()`` is one epoch.

    A sample is a dict: ``depth (H, W)`` float32 [m] (0 = no return), ``K (3, 3)``,
    ``T_base_cam (4, 4)`` (OpenCV camera to base), ``start_q (7,)`` [rad], ``goal_pose (7,)``
    (xyz [m] + wxyz of ``panda_hand`` in the base frame), ``trajectory (32, 7)`` float32 [rad],
    ``dt`` [s], ``graph_planner`` bool, and ``problem`` / ``view`` (row indices in the store).
    Shard order and the buffer draw come from ``rng``; ``shuffle_buffer=0`` yields in store order.
    """

    def __init__(self, path: str, split: str = "train", shuffle_buffer: int = 1024,
                 rng: np.random.Generator | None = None):
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        if shuffle_buffer < 0:
            raise ValueError(f"shuffle_buffer must be >= 0, got {shuffle_buffer}")
        if shuffle_buffer and rng is None:
            raise ValueError("a shuffling loader needs rng (a numpy.random.Generator)")
        self.ds = open_dataset(path)
        self.split, self.buffer, self.rng = split, int(shuffle_buffer), rng
        split_code = SPLITS.index(split)
        scene_split = self.ds.scene_columns()["split"]
        # (problem, view) pairs of this split, sorted by view so each view shard maps to one block
        pv = self.ds.problem_views
        prob = np.repeat(np.arange(len(pv)), pv.shape[1])
        view = pv.reshape(-1)
        keep = (view >= 0) & (scene_split[self.ds.problem_scene[prob]] == split_code)
        order = np.lexsort((prob[keep], view[keep]))
        self.pairs_problem, self.pairs_view = prob[keep][order], view[keep][order]
        self.shard_rows = self.ds["views/depth"].shards[0] if self.ds.n_views else 1
        n_shards = -(-self.ds.n_views // self.shard_rows)
        bounds = np.searchsorted(self.pairs_view, np.arange(n_shards + 1) * self.shard_rows)
        # (view shard k, first pair, end pair) of each shard holding pairs of this split
        self.shards = [(k, bounds[k], bounds[k + 1]) for k in range(n_shards) if bounds[k + 1] > bounds[k]]

    def __len__(self) -> int:
        return len(self.pairs_view)

    def shard_samples(self, k: int, lo: int, hi: int) -> Iterator[dict]:
        """The samples of this split's (problem, view) pairs ``[lo, hi)``, in pair order (sorted by view), from
        one read of view shard ``k`` (whole) and one of the block of problems they belong to. The pairs must
        lie in that shard: an entry ``(k, lo, hi)`` of :attr:`shards`, or a sub-range of one."""
        r = self.ds  # its arrays' failed reads name their shard
        v0, v1 = k * self.shard_rows, min((k + 1) * self.shard_rows, self.ds.n_views)
        depth = r["views/depth"][v0:v1]
        K, T = r["views/K"][v0:v1], r["views/T_base_cam"][v0:v1]
        probs, views = self.pairs_problem[lo:hi], self.pairs_view[lo:hi]
        p0, p1 = int(probs.min()), int(probs.max()) + 1
        block = {f: r[f"problems/{f}"][p0:p1] for f in PROBLEM_FIELDS}
        for p, v in zip(probs.tolist(), views.tolist()):
            i, vi = p - p0, v - v0
            yield {"depth": depth_from_mm(depth[vi]), "K": K[vi], "T_base_cam": T[vi],
                   "start_q": block["start_q"][i], "goal_pose": block["goal_pose"][i],
                   "trajectory": block["trajectory"][i], "dt": float(block["dt"][i]),
                   "graph_planner": bool(block["graph_planner"][i]), "problem": p, "view": v}

    def __iter__(self) -> Iterator[dict]:
        _refuse_loader_workers()
        order = self.rng.permutation(len(self.shards)) if self.rng is not None else range(len(self.shards))
        buf: list[dict] = []
        for s in order:
            for sample in self.shard_samples(*self.shards[s]):
                if len(buf) < self.buffer:
                    buf.append(sample)
                    continue
                if not self.buffer:
                    yield sample
                    continue
                i = int(self.rng.integers(len(buf)))
                buf[i], sample = sample, buf[i]
                yield sample
        if buf:
            for i in self.rng.permutation(len(buf)):
                yield buf[i]


def collate(samples: list[dict]) -> dict[str, np.ndarray]:
    """Stack a list of samples into arrays with a leading batch axis ``(B, ...)``."""
    if not samples:
        raise ValueError("collate needs at least one sample")
    return {k: np.stack([np.asarray(s[k]) for s in samples]) for k in samples[0]}


def _refuse_loader_workers() -> None:
    """A ShardLoader is one stream: in each of several torch DataLoader workers it would yield every
    sample once per worker. Refused there, with where to go instead (torch is looked up, not imported)."""
    torch = sys.modules.get("torch")
    info = torch.utils.data.get_worker_info() if torch is not None else None
    if info is not None and info.num_workers > 1:
        raise RuntimeError("ShardLoader is one stream and would repeat every sample in each of the "
                           f"{info.num_workers} DataLoader workers; use diffusion.data.TrainingSamples, "
                           "which shares an epoch's shards between workers and ranks")
