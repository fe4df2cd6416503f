"""The training loader for torch (diffusion/data.py) under a real DataLoader: whole epochs split between
ranks and workers with every sample once, seeded epochs, a resumable position, views decoded in the workers."""

import numpy as np
import pytest
import torch

from datagen.robot.model import default_robot
from datagen.store.loader import ShardLoader
from diffusion.config import ModelConfig
from diffusion.data import LoaderPosition, TrainingSamples, buffer_order, data_loader, rank_pieces
from diffusion.normalise import Normalisation, depth_points

torch.set_num_threads(1)
MODEL = ModelConfig(image_size=8, patch=4, vit_dim=8, vit_heads=2, unet_channels=(8,))
NORM = Normalisation.for_robot(default_robot())


def stream(path, world, workers, batch, rank, step=0, first_epoch=0, buffer=8, seed=3):
    position = LoaderPosition(first_epoch, 0, world, workers, batch)
    samples = TrainingSamples(ShardLoader(path, "train", 0), buffer, seed, position, step, rank)
    return samples, iter(data_loader(samples, NORM, MODEL))


def pairs(batch):
    return list(zip(batch["problem"].tolist(), batch["view"].tolist()))


def test_two_ranks_two_workers_see_every_sample_once_an_epoch(loader_store):
    path, _ = loader_store
    everything = ShardLoader(path, "train", 0)
    n = len(everything)
    assert n % 4 == 3  # so 3 samples an epoch are dropped: every rank and worker gets the same count
    all_pairs = set(zip(everything.pairs_problem.tolist(), everything.pairs_view.tolist()))
    epochs = {0: [], 1: []}
    for rank in (0, 1):
        samples, it = stream(path, world=2, workers=2, batch=1, rank=rank)
        assert samples.epoch_size == n // 4 * 2
        for e in (0, 1):
            epochs[e].append([p for _ in range(samples.epoch_size) for p in pairs(next(it))])
    for e, (r0, r1) in epochs.items():
        got = r0 + r1
        assert len(got) == len(set(got)) == n - 3, f"epoch {e}: a sample twice or missing"
        assert set(got) <= all_pairs
        assert not set(r0) & set(r1)
    assert epochs[0][0] != epochs[1][0] and epochs[0][1] != epochs[1][1]  # a new order each epoch
    # the same seed gives the same stream
    _, again = stream(path, world=2, workers=2, batch=1, rank=0)
    assert [p for _ in range(n // 4 * 2) for p in pairs(next(again))] == epochs[0][0]


def test_a_resumed_stream_continues_where_the_steps_left_it(loader_store):
    path, _ = loader_store
    for workers in (0, 2):
        _, it = stream(path, world=2, workers=workers, batch=3, rank=1)
        straight = [next(it) for _ in range(12)]  # 36 samples: past the rank's 34-sample epoch
        _, resumed = stream(path, world=2, workers=workers, batch=3, rank=1, step=7)
        for b in straight[7:]:
            r = next(resumed)
            assert pairs(r) == pairs(b)
            np.testing.assert_array_equal(r["points"], b["points"])


def test_views_are_decoded_for_the_model_in_the_loader(loader_store):
    path, cols = loader_store
    _, it = stream(path, world=1, workers=1, batch=5, rank=0)
    b = next(it)
    assert {"points", "valid", "camera"} <= set(b) and not {"depth", "K", "T_base_cam"} & set(b)
    views = b["view"]
    pts, valid = depth_points(cols["views/depth"][views], cols["views/K"][views], cols["views/T_base_cam"][views], 8)
    np.testing.assert_allclose(b["points"], NORM.points(pts), atol=1e-6)
    np.testing.assert_array_equal(b["valid"], valid)
    np.testing.assert_array_equal(b["trajectory"], cols["problems/trajectory"][b["problem"]])
    assert b["points"].shape == (5, 8, 8, 3) and b["points"].dtype == np.float32


def test_pieces_and_buffer_order():
    assert rank_pieces(23, 2, 3).tolist() == [0, 3, 6, 9, 12, 15, 18]  # 6 pieces of 3, 5 dropped
    for n, buffer in [(50, 8), (5, 8), (0, 4), (30, 0)]:
        order = buffer_order(n, buffer, np.random.default_rng(0))
        assert sorted(order.tolist()) == list(range(n))
        assert np.all(order <= np.arange(n) + buffer)  # output j needs no input past j + buffer
    assert buffer_order(30, 0, np.random.default_rng(0)).tolist() == list(range(30))


def test_a_changed_layout_restarts_at_an_unread_epoch():
    saved = LoaderPosition(2, 10, 2, 2, 4).to_dict()
    same, note = LoaderPosition.resumed(saved, 50, 100, 2, 2, 4)
    assert same == LoaderPosition(**saved) and note is None
    moved, note = LoaderPosition.resumed(saved, 50, 100, 1, 2, 8)
    # 40 steps over 2 workers of 25-sample pieces: each worker read 80 samples, epochs 2..5 begun
    assert moved == LoaderPosition(6, 50, 1, 2, 8)
    assert note == "loader layout changed (world_size 2 -> 1, batch 4 -> 8): the data restarts at epoch 6"
    fresh, note = LoaderPosition.resumed(None, 30, 100, 1, 1, 8)
    assert fresh == LoaderPosition(0, 30, 1, 1, 8) and "no loader position" in note
    assert LoaderPosition.resumed(None, 0, 100, 1, 1, 8)[1] is None


def test_refusals(loader_store):
    path, _ = loader_store
    with pytest.raises(ValueError, match=r"71 samples, fewer than the 2 process\(es\) x 40 loader worker"):
        stream(path, world=2, workers=40, batch=1, rank=0)
    samples = TrainingSamples(ShardLoader(path, "train", 0), 8, 0, LoaderPosition(0, 0, 1, 2, 1), 0)
    with pytest.raises(ValueError, match="laid out for 2 loader workers, not 0"):
        next(iter(torch.utils.data.DataLoader(samples, batch_size=1, num_workers=0)))
    with pytest.raises(ValueError, match="rank 2 is not in a world of 2"):
        stream(path, world=2, workers=1, batch=1, rank=2)


def test_zero_and_one_worker_read_the_same_stream(loader_store):
    path, _ = loader_store
    _, a = stream(path, world=1, workers=0, batch=4, rank=0)
    _, b = stream(path, world=1, workers=1, batch=4, rank=0)
    for _ in range(20):  # past an epoch
        assert pairs(next(a)) == pairs(next(b))
    assert LoaderPosition.resumed(LoaderPosition(1, 5, 1, 1, 4).to_dict(), 9, 71, 1, 0, 4) == \
        (LoaderPosition(1, 5, 1, 0, 4), None)


def test_shard_loader_refuses_several_dataloader_workers(loader_store):
    """The single-stream loader, wrapped as an IterableDataset for a 2-worker DataLoader, would repeat
    every sample per worker: it refuses, naming the loader that shares the shards out."""
    loader = ShardLoader(loader_store[0], "train", 0)

    class Wrapped(torch.utils.data.IterableDataset):
        def __iter__(self):
            return iter(loader)

    assert len(list(torch.utils.data.DataLoader(Wrapped(), batch_size=None, num_workers=1))) == len(loader)
    with pytest.raises(RuntimeError, match="TrainingSamples"):
        list(torch.utils.data.DataLoader(Wrapped(), batch_size=None, num_workers=2))
