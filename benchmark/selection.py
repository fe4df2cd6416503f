"""Which problems of a split a benchmark run takes: some sets only, and a sample balanced over the sets.

A problem's *set* is the set name an importer kept (``problems/label``: MπNet's ``cubby_neutral_start``,
a MotionBenchMaker scenario) where the store has one, else its scene family (cubby, tabletop, ...).
Stores are sorted by scene, so the first N problems (``--limit``) are one or two sets; a sample takes the
first N of :func:`balanced_order` instead, which deals out the families in turns and within each family
its sets (MπNet's cubby holds three): any N of it is balanced over both. A larger sample of the same seed
holds a smaller one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

SAMPLE_KEY = 2  # spawn key of the sample's stream under the run's seed (the runner's views use others)


def _rank_in_group(groups: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Each index's position ``(n,)`` within its group in ``order`` (a permutation listing the members
    of each group together)."""
    n = len(order)
    g = groups[order]
    first = np.r_[0, np.flatnonzero(g[1:] != g[:-1]) + 1]  # where each group starts in order
    rank = np.empty(n, int)
    rank[order] = np.arange(n) - np.repeat(first, np.diff(np.r_[first, n]))
    return rank


def balanced_order(sets: np.ndarray, families: np.ndarray, seed: int) -> np.ndarray:
    """A seeded order ``(n,)`` of the problems whose set and family names are ``sets (n,)`` and
    ``families (n,)``, dealing out the families in turns and, within a family, its sets in turns: any
    first N of it has family counts at most one apart, and within a family set counts at most one apart
    (among those with problems left). Members are in a random order within their set, and each round's
    families (and sets) in a random order."""
    set_code = np.unique(np.asarray(sets), return_inverse=True)[1].reshape(-1)
    family_code = np.unique(np.asarray(families), return_inverse=True)[1].reshape(-1)
    n = len(set_code)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SAMPLE_KEY,)))
    shuffled = rng.permutation(n)
    in_set = _rank_in_group(set_code, shuffled[np.argsort(set_code[shuffled], kind="stable")])
    in_family = _rank_in_group(family_code, np.lexsort((rng.random(n), in_set, family_code)))
    return np.lexsort((rng.random(n), in_family))  # by round, then a random order of the round's families


def stratified_sample(sets: np.ndarray, families: np.ndarray, n: int, seed: int) -> np.ndarray:
    """The first ``n`` of :func:`balanced_order`, as indices into ``sets`` in ascending order (all of
    them when ``n`` is at least their number)."""
    return np.sort(balanced_order(sets, families, seed)[:n])


def chosen_sets(names: Sequence[str], sets: np.ndarray, families: np.ndarray) -> np.ndarray:
    """Mask ``(n,)`` of the problems whose set or family (``sets``, ``families``: ``(n,)`` names) is one
    of ``names``; a name that is neither is a ValueError listing what there is."""
    known = dict.fromkeys([*np.unique(sets).tolist(), *np.unique(families).tolist()])
    unknown = [x for x in names if x not in known]
    if unknown:
        raise ValueError(f"unknown set {unknown[0]!r} in --sets: the problems here are in "
                         f"{', '.join(known) or 'no set'}")
    return np.isin(sets, list(names)) | np.isin(families, list(names))
