"""Training data for torch: an endless ``IterableDataset`` over a store's split, shared out between
DataLoader workers and distributed ranks, with its views decoded (depth -> points) in the workers.

An epoch, for a world of R ranks with W loader workers each, over the N samples of the split:

- the store's view shards are put in an order drawn from ``(seed, epoch)`` (the same on every rank and
  worker) and their samples concatenated into one stream;
- the stream is cut into R W pieces of ``m = N // (R W)`` samples, rank r's worker w reading piece
  ``r W + w``: every rank and worker gets the same number of samples per epoch, so no rank runs out first
  and leaves the others waiting in a collective, and the workers' epochs stay in step. The last
  ``N mod (R W)`` samples of the stream (< R W; the end of that epoch's last shards, so other samples each
  epoch) are dropped from the epoch; nothing is repeated;
- each worker's stream puts its piece through a shuffle buffer drawn from ``(seed, epoch, rank, stream)``.

Within an epoch every kept sample is yielded exactly once over all ranks and workers. A worker reads whole
shards; a shard that straddles two pieces is read by both readers (each keeps its part), at most R W - 1
extra shard reads an epoch. The buffer shuffles sample *positions* before any data is read, so where the
stream starts (a resumed run) costs no reading of what came before.

A worker's epochs follow one another without a break, so batches run across epoch boundaries, and a
DataLoader hands out batch i from worker i mod W (in order): after s steps of batch b, worker w has given
``(s // W + (w < s % W)) b`` samples. That is the whole loader position (:class:`LoaderPosition`); a
resumed DataLoader, which starts at worker 0, has its worker w carry on stream ``(w + s) mod W``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
from collections.abc import Iterator

import numpy as np
import torch.utils.data

from datagen.store.loader import ShardLoader, collate
from diffusion.config import ModelConfig
from diffusion.model import decoded
from diffusion.normalise import Normalisation


def rank_pieces(n: int, world_size: int, workers: int) -> np.ndarray:
    """Stream boundaries ``(world_size * workers + 1,)`` of the equal pieces of an epoch of ``n`` samples: rank r,
    worker w reads ``[b[r W + w], b[r W + w + 1])``; the last ``n mod (world_size * workers)`` belong to none."""
    return np.arange(world_size * workers + 1) * (n // (world_size * workers))


def segments(sizes: np.ndarray, order: np.ndarray, lo: int, hi: int) -> list[tuple[int, int, int]]:
    """``(shard, a, b)`` runs, samples ``a:b`` of ``shard``, covering positions ``[lo, hi)`` of the stream that
    concatenates the shards of ``sizes (S,)`` in ``order (S,)``."""
    ends = np.cumsum(sizes[order])
    out = []
    for s, start, end in zip(order.tolist(), (ends - sizes[order]).tolist(), ends.tolist()):
        a, b = max(lo, start), min(hi, end)
        if a < b:
            out.append((s, a - start, b - start))
    return out


def buffer_order(n: int, buffer: int, rng: np.random.Generator) -> np.ndarray:
    """The order ``(n,)`` in which a shuffle buffer of ``buffer`` slots (``datagen.store.loader.ShardLoader``'s) emits
    inputs ``0..n-1``: each input past the first ``buffer`` takes the place of a random slot, whose occupant
    is emitted; at the end the buffer empties in random order. Output j is an input < j + buffer + 1."""
    if buffer == 0:
        return np.arange(n)
    buf = list(range(min(buffer, n)))
    slots = rng.integers(len(buf), size=max(0, n - len(buf))).tolist() if buf else []
    out = []
    for i, j in zip(range(len(buf), n), slots):
        out.append(buf[j])
        buf[j] = i
    out.extend(np.asarray(buf)[rng.permutation(len(buf))].tolist())
    return np.asarray(out, dtype=np.int64)


@dataclasses.dataclass(frozen=True)
class LoaderPosition:
    """Where the training data stands: from trainer step ``since_step`` on, the stream of layout
    (``world_size`` ranks, ``workers`` workers, ``batch`` per rank) was read from the start of epoch
    ``first_epoch``; the current step gives the rest (see the module docstring)."""

    first_epoch: int
    since_step: int
    world_size: int
    workers: int
    batch: int

    @property
    def streams(self) -> int:
        """Sample streams per rank: one per worker, or the training process's own with 0 workers."""
        return max(1, self.workers)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def resumed(saved: dict | None, step: int, n: int, world_size: int, workers: int, batch: int
                ) -> tuple[LoaderPosition, str | None]:
        """The position to continue a run at ``step`` over ``n`` samples with this layout, and a note when
        it cannot continue the saved stream exactly (a changed layout, or a checkpoint written before the
        loader position was saved): the data then restarts at an epoch the saved run never began."""
        layout = {"world_size": world_size, "workers": workers, "batch": batch}
        if saved is None:
            note = None if step == 0 else "the checkpoint has no loader position: the data restarts at epoch 0"
            return LoaderPosition(0, step, **layout), note
        old = LoaderPosition(**saved)
        if (old.world_size, old.streams, old.batch) == (world_size, max(1, workers), batch):
            return dataclasses.replace(old, workers=workers), None  # 0 and 1 workers read the same stream
        per_worker = n // (old.world_size * old.streams)
        done = -(-(step - old.since_step) // old.streams) * old.batch  # samples of the furthest worker
        first = old.first_epoch + done // max(1, per_worker) + 1
        changed = ", ".join(f"{k} {getattr(old, k)} -> {v}" for k, v in layout.items() if getattr(old, k) != v)
        note = f"loader layout changed ({changed}): the data restarts at epoch {first}"
        return LoaderPosition(first, step, **layout), note


class TrainingSamples(torch.utils.data.IterableDataset):
    """The endless sample stream of one rank over ``loader``'s split (see the module docstring), starting at
    ``position`` as of trainer step ``step``; each sample is a :class:`datagen.store.loader.ShardLoader` sample.
    :func:`data_loader` batches it (and decodes the views) in ``position.workers`` workers.

    ``loader`` supplies the split's index tables and whole-shard reads; its own shuffling is not used.
    """

    def __init__(self, loader: ShardLoader, shuffle_buffer: int, seed: int, position: LoaderPosition,
                 step: int, rank: int = 0):
        if shuffle_buffer < 0:
            raise ValueError(f"shuffle_buffer must be >= 0, got {shuffle_buffer}")
        if not 0 <= rank < position.world_size:
            raise ValueError(f"rank {rank} is not in a world of {position.world_size}")
        split, path = loader.split, loader.ds.path
        self.loader = loader
        self.sizes = np.array([hi - lo for _, lo, hi in self.loader.shards], dtype=np.int64)
        self.buffer, self.seed, self.position, self.step, self.rank = shuffle_buffer, seed, position, step, rank
        self.bounds = rank_pieces(len(self.loader), position.world_size, position.streams)
        self.epoch_size = int(self.bounds[1]) * position.streams  # samples of this rank an epoch
        if self.epoch_size == 0:
            raise ValueError(f"split {split!r} of {path} has {len(self.loader)} samples, fewer than the "
                             f"{position.world_size} process(es) x {position.streams} loader worker(s) that "
                             f"each need one")

    def _worker(self) -> int:
        info = torch.utils.data.get_worker_info()
        n = 0 if info is None else info.num_workers
        if n != self.position.workers:
            raise ValueError(f"the dataset was laid out for {self.position.workers} loader workers, not {n}")
        return 0 if info is None else info.id

    def __iter__(self) -> Iterator[dict]:
        p = self.position
        steps = self.step - p.since_step
        # A new DataLoader takes its first batch from worker 0; in the run it continues, step `steps` came
        # from stream `steps mod W`: worker w carries on stream (w + steps) mod W.
        stream = (self._worker() + steps) % p.streams
        done = (steps // p.streams + (stream < steps % p.streams)) * p.batch
        piece = self.rank * p.streams + stream
        lo, hi = int(self.bounds[piece]), int(self.bounds[piece + 1])
        epoch, offset = p.first_epoch + done // (hi - lo), done % (hi - lo)
        for e in itertools.count(epoch):
            yield from self._epoch(e, stream, lo, hi, offset)
            offset = 0

    def _epoch(self, epoch: int, stream: int, lo: int, hi: int, offset: int) -> Iterator[dict]:
        """Samples ``offset:`` of ``stream``'s piece ``[lo, hi)`` of ``epoch``, in buffer order."""
        order = np.random.default_rng([self.seed, epoch]).permutation(len(self.sizes))
        segs = segments(self.sizes, order, lo, hi)
        emitted = buffer_order(hi - lo, self.buffer, np.random.default_rng([self.seed, epoch, self.rank, stream]))
        when = np.empty_like(emitted)
        when[emitted] = np.arange(len(emitted))  # output position of each input position
        seg_of = np.repeat(np.arange(len(segs)), [b - a for _, a, b in segs])
        seg_start = np.concatenate([[0], np.cumsum([b - a for _, a, b in segs])])
        held: dict[int, dict] = {}  # input position -> sample read but not yet yielded
        for j in range(offset, len(emitted)):
            i = int(emitted[j])
            if i not in held:  # first sample needed from its run: read the run, keep what is still to come
                g = int(seg_of[i])
                s, a, b = segs[g]
                k, first, _ = self.loader.shards[s]
                for pos, sample in enumerate(self.loader.shard_samples(k, first + a, first + b), int(seg_start[g])):
                    if when[pos] >= j:
                        held[pos] = sample
            yield held.pop(i)


class BatchDecoder:
    """``collate_fn``: stacks samples (:func:`datagen.store.loader.collate`) and decodes their views for the model
    (:func:`diffusion.model.decoded`), so with loader workers the decoding runs in them."""

    def __init__(self, norm: Normalisation, cfg: ModelConfig):
        self.norm, self.cfg = norm, cfg

    def __call__(self, samples: list[dict]) -> dict:
        return decoded(self.norm, self.cfg, collate(samples))


def own_process_group(_worker_id: int) -> None:
    """``worker_init_fn``: a loader worker leaves the training process's process group, so a stop signal to
    the group (the terminal's Ctrl-C, ``timeout``, ``kill -- -PGID``, a batch scheduler) reaches the training
    process alone, which finishes its step, checkpoints and shuts the workers down (a worker that died of it
    would fail the trainer wherever it is, mid-step or mid-checkpoint). A SIGTERM to the worker itself still
    ends it (that is how its DataLoader stops a stuck one), and so does the training process's death (torch's
    worker watchdog)."""
    import os

    os.setpgrp()


def data_loader(dataset: TrainingSamples, norm: Normalisation, cfg: ModelConfig) -> torch.utils.data.DataLoader:
    """The DataLoader of ``dataset``'s layout: ``position.batch`` samples a batch, ``position.workers`` workers."""
    p = dataset.position
    return torch.utils.data.DataLoader(dataset, batch_size=p.batch, num_workers=p.workers,
                                       collate_fn=BatchDecoder(norm, cfg),
                                       worker_init_fn=own_process_group if p.workers else None)


@contextlib.contextmanager
def batches(loader: torch.utils.data.DataLoader) -> Iterator[Iterator[dict]]:
    """An iterator over ``loader`` whose worker processes are shut down when the block ends, before a stop
    signal is raised again: a worker left behind by a killed parent can block forever flushing its queue
    (and keep the parent's stdout open)."""
    it = iter(loader)
    try:
        yield it
    finally:
        shutdown = getattr(it, "_shutdown_workers", None)  # torch's multi-process iterator; none with 0 workers
        if shutdown is not None:
            shutdown()
