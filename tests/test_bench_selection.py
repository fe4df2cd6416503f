"""Which problems a run takes: ``--sets`` keeps the sets or families named, ``--sample N`` deals out the
families and, within each, the sets in turns (balanced, nested, seeded), and the run says what it took
and records it in the experiment's setup."""

from collections import Counter

import numpy as np
import pytest
from bench_stores import write_store
from typer.testing import CliRunner

from benchmark.cases import DatasetCases
from benchmark.cli import app
from benchmark.results import DB_NAME, read_entries
from benchmark.selection import balanced_order, chosen_sets, stratified_sample

CLI = CliRunner()


def spread(counts: dict, pool: dict) -> int:
    """Largest difference between the counts of groups that still had members left in ``pool``."""
    open_ = [counts.get(k, 0) for k in pool if counts.get(k, 0) < pool[k]]
    full = [counts.get(k, 0) for k in pool]
    return max(full) - min(open_) if open_ else 0


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_every_prefix_is_balanced_over_families_and_their_sets(seed):
    # uneven on purpose: a family of one big set, a family of three sets of different sizes, a tiny family
    sets = np.array(["big"] * 20 + ["c_a"] * 9 + ["c_b"] * 3 + ["c_c"] * 6 + ["t"] * 2)
    families = np.array(["wide"] * 20 + ["cubby"] * 18 + ["tiny"] * 2)
    order = balanced_order(sets, families, seed)
    assert sorted(order.tolist()) == list(range(len(sets)))  # every problem once
    fam_pool, set_pool = Counter(families), Counter(sets)
    for n in range(1, len(sets) + 1):
        taken = order[:n]
        fam = Counter(families[taken])
        assert spread(fam, fam_pool) <= 1, (n, fam)
        within = Counter(sets[taken][families[taken] == "cubby"])
        assert spread(within, {k: set_pool[k] for k in ("c_a", "c_b", "c_c")}) <= 1, (n, within)


def test_a_sample_is_seeded_nested_and_in_store_order():
    sets = np.repeat(np.array(["a", "b", "c"]), [10, 5, 7])
    families = sets
    small, large = stratified_sample(sets, families, 6, 3), stratified_sample(sets, families, 12, 3)
    assert set(small) <= set(large) and np.all(np.diff(large) > 0)
    np.testing.assert_array_equal(small, stratified_sample(sets, families, 6, 3))
    assert not np.array_equal(small, stratified_sample(sets, families, 6, 4))
    assert Counter(sets[small]) == {"a": 2, "b": 2, "c": 2}
    np.testing.assert_array_equal(stratified_sample(sets, families, 100, 0), np.arange(len(sets)))


def test_sets_match_a_set_or_a_family_and_an_unknown_one_is_named():
    sets = np.array(["cubby_a", "cubby_b", "box"])
    families = np.array(["cubby", "cubby", "external"])
    np.testing.assert_array_equal(chosen_sets(["cubby"], sets, families), [True, True, False])
    np.testing.assert_array_equal(chosen_sets(["box", "cubby_b"], sets, families), [False, True, True])
    with pytest.raises(ValueError, match="unknown set 'shelf' in --sets: the problems here are in box, cubby_a"):
        chosen_sets(["shelf"], sets, families)


LABELS = ["tabletop_x", "tabletop_y", "cubby_x"]
SCENE_LABEL = [0, 1, 2, 2]  # the set of each scene's problems
PER_SCENE = 3


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    """An imported-style store: four test scenes (two tabletop, two cubby), three problems each, three sets."""
    return write_store(str(tmp_path_factory.mktemp("sel") / "sets.zarr"), ["tabletop", "tabletop", "cubby", "cubby"],
                       PER_SCENE, LABELS, SCENE_LABEL)


def test_cases_take_the_sets_named_and_a_balanced_sample(store):
    labels = np.repeat(np.array(LABELS)[SCENE_LABEL], PER_SCENE)
    cubby = DatasetCases(store, "test", sets=["cubby"])
    np.testing.assert_array_equal(cubby.indices, np.flatnonzero(labels == "cubby_x"))
    both = DatasetCases(store, "test", sets=["tabletop_y", "cubby_x"], sample=4, seed=5)
    assert both.per_set() == {"tabletop_y": 2, "cubby_x": 2}
    assert both.selection() == {"sets": ["tabletop_y", "cubby_x"], "sample": 4,
                                "taken": {"tabletop_y": 2, "cubby_x": 2}}
    # two families: tabletop's two sets share its half of the sample
    s = DatasetCases(store, "test", sample=4, seed=0)
    assert Counter(labels[s.indices]) == {"cubby_x": 2, "tabletop_x": 1, "tabletop_y": 1}
    assert DatasetCases(store, "test").selection() == {}


def test_run_says_what_it_took_and_the_setup_records_it(store, tmp_path):
    out = tmp_path / "o"
    args = ["run", "--planner", "linear", "--planner-arg", "ik_starts=8", "--dataset", store, "--observation",
            "mesh", "--out", str(out)]
    r = CLI.invoke(app, [*args, "--sample", "4", "--seed", "2"])
    assert r.exit_code == 0, r.output
    taken = DatasetCases(store, "test", sample=4, seed=2)
    line = next(ln for ln in r.output.splitlines() if ln.startswith("problems:"))
    assert line == ("problems: a sample of 4 of the 12 in the test split, balanced over 2 families and 3 sets "
                    "(--seed 2): " + ", ".join(f"{k} {v}" for k, v in taken.per_set().items()))
    r = CLI.invoke(app, [*args, "--limit", "3"])
    assert r.exit_code == 0, r.output
    assert "problems: the first 3 of the 12 in the test split, in store order: tabletop_x 3 (1 of the 3 sets: " \
           "--sample 3 balances over them)" in r.output
    entries = read_entries(str(out / DB_NAME))  # the results' own reader: whatever the file's layout
    # two experiments: the sample (its selection in the setup) and the split's first problems (none)
    assert len(entries) == 2
    sampled = [e for e in entries if "selection" in e["experiment"]["setup"]]
    assert len(sampled) == 1 and sampled[0]["experiment"]["setup"]["selection"] == {"sample": 4,
                                                                                  "taken": taken.per_set()}
    assert sorted(r["problem"] for r in sampled[0]["rows"]) == taken.indices.tolist()
    rest = [e for e in entries if e is not sampled[0]]
    assert sorted(r["problem"] for r in rest[0]["rows"]) == [0, 1, 2]


def test_bad_selections_are_one_line_errors(store, tmp_path):
    base = ["run", "--planner", "linear", "--dataset", store, "--observation", "mesh", "--out", str(tmp_path / "o")]
    for extra, message in ((["--sets", "shelf"], "unknown set 'shelf' in --sets"),
                           (["--sets", "cubby,"], "--sets must be set or family names separated by commas"),
                           (["--sample", "0"], "--sample must be >= 1"),
                           (["--sample", "3", "--limit", "2"], "--limit must be left out with --sample"),
                           (["--split", "train"], "an imported store has all its scenes in the split given at "
                                                  "import (test): pick --split test or all")):
        r = CLI.invoke(app, base + extra)
        assert r.exit_code == 1 and message in r.output and len(r.output.strip().splitlines()) == 1, (extra, r.output)


def test_run_all_passes_the_selection_to_each_run(store, tmp_path):
    runs = tmp_path / "runs.yaml"
    runs.write_text("- {planner: linear, args: {ik_starts: 8}}\n")
    out = tmp_path / "o"
    r = CLI.invoke(app, ["run-all", "--runs", str(runs), "--dataset", store, "--observation", "mesh", "--out", str(out),
                         "--sets", "tabletop", "--sample", "3", "--seed", "4"])
    assert r.exit_code == 0, r.output
    taken = DatasetCases(store, "test", sets=["tabletop"], sample=3, seed=4)
    (entry,) = read_entries(str(out / DB_NAME))
    assert entry["experiment"]["setup"]["selection"] == {"sets": ["tabletop"], "sample": 3, "taken": taken.per_set()}
    assert entry["experiment"]["setup"]["seed"] == 4
    assert sorted(r["problem"] for r in entry["rows"]) == taken.indices.tolist()
