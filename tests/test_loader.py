"""The training loader: every (problem, kept view) of a split exactly once per epoch, shuffled."""

import numpy as np
import pytest

from datagen.store.dataset import open_dataset
from datagen.store.loader import ShardLoader, collate
from datagen.store.splits import SPLITS


def expected_pairs(cols, split):
    split_of = cols["scenes/split"][cols["problems/scene"]]
    return {(p, int(v)) for p, row in enumerate(cols["problems/views"]) for v in row
            if v >= 0 and split_of[p] == SPLITS.index(split)}


@pytest.mark.parametrize("split", SPLITS)
def test_epoch_covers_each_sample_once(loader_store, split):
    path, cols = loader_store
    loader = ShardLoader(path, split, shuffle_buffer=8, rng=np.random.default_rng(0))
    got = [(s["problem"], s["view"]) for s in loader]
    assert len(got) == len(set(got)) == len(loader)
    assert set(got) == expected_pairs(cols, split)


def test_sample_contents_match_the_store(loader_store):
    path, cols = loader_store
    s = next(iter(ShardLoader(path, "train", shuffle_buffer=0)))
    p, v = s["problem"], s["view"]
    np.testing.assert_allclose(s["depth"], cols["views/depth"][v] / 1000.0, rtol=1e-6)
    np.testing.assert_array_equal(s["trajectory"], cols["problems/trajectory"][p])
    np.testing.assert_array_equal(s["start_q"], cols["problems/start_q"][p])
    np.testing.assert_array_equal(s["goal_pose"], cols["problems/goal_pose"][p])
    np.testing.assert_array_equal(s["T_base_cam"], cols["views/T_base_cam"][v])
    assert s["dt"] == cols["problems/dt"][p] and s["graph_planner"] == cols["problems/graph_planner"][p]
    assert s["depth"].dtype == np.float32


def test_shuffling_is_seeded_and_changes_per_epoch(loader_store):
    path, _ = loader_store
    order = lambda loader: [(s["problem"], s["view"]) for s in loader]  # noqa: E731
    a = ShardLoader(path, "train", shuffle_buffer=16, rng=np.random.default_rng(5))
    b = ShardLoader(path, "train", shuffle_buffer=16, rng=np.random.default_rng(5))
    e1, e2 = order(a), order(a)
    assert e1 == order(b)  # same seed, same order
    assert e1 != e2 and sorted(e1) == sorted(e2)  # a new order each epoch, same samples
    plain = order(ShardLoader(path, "train", shuffle_buffer=0))
    assert plain == sorted(plain, key=lambda pv: (pv[1], pv[0])) and e1 != plain


def test_collate_stacks(loader_store):
    path, _ = loader_store
    it = iter(ShardLoader(path, "train", shuffle_buffer=0))
    batch = collate([next(it) for _ in range(5)])
    assert batch["depth"].shape == (5, 16, 16) and batch["trajectory"].shape == (5, 32, 7)
    assert batch["graph_planner"].dtype == bool
    with pytest.raises(ValueError, match="at least one sample"):
        collate([])


def test_bad_arguments(loader_store):
    path, _ = loader_store
    with pytest.raises(ValueError, match="unknown split 'dev'"):
        ShardLoader(path, "dev")
    with pytest.raises(ValueError, match="needs rng"):
        ShardLoader(path, "train", shuffle_buffer=4)
    assert open_dataset(path).n_views == 40
