"""The zarr format: writer ↔ reader round trip, layout, splits, validator messages."""

import os

import numpy as np
import pytest
import zarr

from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.store.dataset import (
    ARRAYS,
    CONVENTIONS,
    INTEGRITY,
    SCHEMA,
    VERSION,
    DatasetError,
    DatasetWriter,
    Layout,
    depth_from_mm,
    depth_to_mm,
    normalization,
    open_dataset,
    robot_attrs,
    scene_split,
    scenes_to_columns,
    validate_structure,
)
from datagen.store.splits import SPLITS
from datagen.world.scene import Cuboid, Cylinder, Scene


def make_columns(rng, S=6, per_scene=3, views_per_scene=2, res=16):
    """A small, schema-valid dataset in memory: columns keyed by array name, and its scenes."""
    robot = default_robot()
    scenes = [Scene.from_primitives(
        "tabletop" if i % 2 else "cubby",
        [Cuboid(rng.uniform(0.3, 0.8, 3), rng.uniform(0.05, 0.2, 3)) for _ in range(i % 3 + 1)],
        [Cylinder(rng.uniform(0.3, 0.8, 3), 0.05, 0.2)] * (i % 2)) for i in range(S)]
    cols = {f"scenes/{k}": v for k, v in scenes_to_columns(scenes).items()}
    cols["scenes/split"] = scene_split(0, np.arange(S))
    P, V = S * per_scene, S * views_per_scene
    q = NEUTRAL_Q + rng.uniform(-0.2, 0.2, (P, 32, 7))
    start, goal = q[:, 0], q[:, -1]
    cols.update({
        "problems/scene": np.repeat(np.arange(S), per_scene).astype(np.int32),
        "problems/origin": rng.integers(0, 4, P).astype(np.int8),
        "problems/start_q": start, "problems/goal_pose": robot.ee_pose(q[:, -1].astype(np.float32)),
        "problems/goal_q": goal, "problems/goal_ik": np.stack([goal, goal], 1),
        "problems/n_goal_ik": rng.integers(1, 3, P).astype(np.int32),
        "problems/trajectory": q.astype(np.float32), "problems/dt": rng.uniform(0.02, 0.1, P),
        "problems/graph_planner": rng.random(P) < 0.3, "problems/solve_time": rng.random(P).astype(np.float32),
        "problems/iterations": rng.integers(1, 100, P).astype(np.int32),
        "views/scene": np.repeat(np.arange(S), views_per_scene).astype(np.int32),
        "views/depth": rng.integers(0, 3000, (V, res, res)).astype(np.uint16),
        "views/K": np.tile(np.eye(3), (V, 1, 1)), "views/T_base_cam": np.tile(np.eye(4), (V, 1, 1)),
    })
    views = -np.ones((P, 4), np.int32)
    views[:, 0] = cols["problems/scene"] * views_per_scene
    views[::2, 1] = cols["problems/scene"][::2] * views_per_scene + 1
    cols["problems/views"] = views
    # the first waypoint is the start exactly, as the solver makes it
    cols["problems/start_q"] = cols["problems/trajectory"][:, 0].astype(np.float64)
    return cols, scenes


def write(path, cols, layout=Layout(chunk_rows=4, shard_rows=8, view_chunk_rows=2, view_shard_rows=4),
          block=5, **kw):
    rows = {"scenes": len(cols["scenes/kind"]), "problems": len(cols["problems/scene"]),
            "views": len(cols["views/scene"])}
    dims = {"K": cols["scenes/cuboid_centers"].shape[1], "C": cols["scenes/cylinder_centers"].shape[1],
            "G": 2, "M": 4, "H": cols["views/depth"].shape[1], "W": cols["views/depth"].shape[2]}
    attrs = {"schema": SCHEMA, "version": VERSION, "robot": robot_attrs(), "config": {}, "seed": 0,
             "package_version": "0", "counts": rows, "render_backend": "tiny",
             "normalization": normalization(cols["problems/trajectory"])}
    w = DatasetWriter(str(path), rows, dims, attrs, layout=layout, **kw)
    for group in ("scenes", "problems", "views"):
        names = [n for n in cols if n.startswith(group + "/")]
        n = rows[group]
        for i in range(0, n, block):  # blocks that straddle shard boundaries on purpose
            w.append({k: cols[k][i:i + block] for k in names})
    return w.close()


@pytest.fixture
def dataset(tmp_path):
    cols, scenes = make_columns(np.random.default_rng(1))
    path = tmp_path / "d.zarr"
    write(path, cols)
    return path, cols, scenes


def test_round_trip_every_array(dataset):
    path, cols, _ = dataset
    root = zarr.open_group(str(path), mode="r")
    assert root.attrs["schema"] == SCHEMA and root.attrs["robot"]["ee_frame"] == "panda_hand"
    for name, spec in ARRAYS.items():
        arr = root[name]
        assert str(arr.dtype) == spec.dtype, name
        np.testing.assert_array_equal(arr[...], cols[name].astype(spec.dtype), err_msg=name)
        # sharded along axis 0 only, inner chunks inside shards
        assert arr.shards[1:] == tuple(max(1, d) for d in arr.shape[1:]), name
        assert arr.shards[0] % arr.chunks[0] == 0, name
    assert root["views/depth"].shards[0] == 4 and root["problems/trajectory"].shards[0] == 8
    assert list(root["scenes/kind"].attrs["labels"]) == ["cubby", "merged_cubby", "tabletop", "dresser",
                                                         "external"]
    assert list(root["scenes/split"].attrs["labels"]) == list(SPLITS)


def test_reader_objects(dataset):
    path, cols, scenes = dataset
    ds = open_dataset(str(path))
    assert (ds.n_scenes, ds.n_problems, ds.n_views) == (6, 18, 12)
    s = ds.scene(2)
    assert s.kind == scenes[2].kind and s.n_cuboids == scenes[2].n_cuboids
    np.testing.assert_allclose(s.cuboid_dims, scenes[2].cuboid_dims, atol=1e-7)
    p = ds.problem(5)
    assert p.scene == 1 and len(p.goal_ik) == cols["problems/n_goal_ik"][5]
    t = ds.trajectory(5)
    assert t.q.shape == (32, 7) and t.dt == cols["problems/dt"][5]
    views = ds.views_of(4)  # even problem: two views
    assert len(views) == 2 and views[0].depth.dtype == np.float32
    np.testing.assert_allclose(views[0].depth, cols["views/depth"][cols["problems/views"][4, 0]] / 1000.0, rtol=1e-6)
    for split in SPLITS:
        idx = ds.problems_in_split(split)
        assert all(ds.problem_split(j) == split for j in idx)
    assert sum(len(ds.problems_in_split(s)) for s in SPLITS) == ds.n_problems
    assert ds.problem_kind(3) == "tabletop"
    with pytest.raises(IndexError, match=r"problem index 18 out of range \[0, 18\)"):
        ds.problem(18)
    with pytest.raises(ValueError, match="unknown split 'dev'"):
        ds.problems_in_split("dev")


def test_validator_accepts_and_names_defects(dataset, tmp_path):
    path, cols, _ = dataset
    assert validate_structure(open_dataset(str(path))) == []
    bad = dict(cols)
    bad["problems/dt"] = cols["problems/dt"].copy()
    bad["problems/dt"][3] = np.nan
    bad["problems/views"] = cols["problems/views"].copy()
    bad["problems/views"][0, 0] = 11  # a view of scene 5 listed by a problem of scene 0
    bad["problems/trajectory"] = cols["problems/trajectory"].copy()
    bad["problems/trajectory"][2, 5, 3] = 0.5  # joint 4 must stay below -0.07
    write(tmp_path / "bad.zarr", bad)
    errors = validate_structure(open_dataset(str(tmp_path / "bad.zarr")))
    assert "problems/dt: 1 NaN/inf values" in errors
    assert "problems/views: a view of another scene" in errors
    assert "problems/trajectory: 1 configurations outside the joint limits" in errors


def test_writer_refuses_overwrite_and_wrong_blocks(dataset):
    path, cols, _ = dataset
    with pytest.raises(FileExistsError, match="exists; pass --overwrite"):
        write(path, cols)
    write(path, cols, overwrite=True)  # replaced in place, still valid
    assert validate_structure(open_dataset(str(path))) == []
    with pytest.raises(DatasetError, match=r"problems/start_q: block float64\(6,\) does not match"):
        bad = dict(cols)
        bad["problems/start_q"] = cols["problems/start_q"][:, :6]
        write(path, bad, overwrite=True)


def test_open_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no dataset at"):
        open_dataset(str(tmp_path / "missing.zarr"))
    zarr.open_group(str(tmp_path / "other.zarr"), mode="w").attrs["schema"] = "something"
    with pytest.raises(DatasetError, match="schema is 'something', expected 'seeder-dataset'"):
        open_dataset(str(tmp_path / "other.zarr"))


def test_split_is_stable_and_80_10_10():
    s = scene_split(7, np.arange(1000))
    assert np.bincount(s, minlength=3).tolist() == [800, 100, 100]
    # a scene's split depends on (seed, index) only: not on how many scenes there are or their order
    np.testing.assert_array_equal(scene_split(7, np.arange(37)), s[:37])
    np.testing.assert_array_equal(scene_split(7, np.array([993, 5])), s[[993, 5]])
    assert not np.array_equal(scene_split(8, np.arange(1000)), s)


def test_depth_codec():
    d = np.array([[0.0, 1.2344, np.nan], [70.0, -1.0, 0.0005]], np.float32)
    mm = depth_to_mm(d)
    assert mm.tolist() == [[0, 1234, 0], [65535, 0, 0]]  # clipped at 65.535 m; invalid = 0 = no return
    np.testing.assert_allclose(depth_from_mm(mm)[0, 1], 1.234, rtol=1e-6)


def test_normalization_statistics():
    q = np.random.default_rng(0).normal(0.5, 2.0, (50, 32, 7))
    n = normalization(q)
    np.testing.assert_allclose(n["joint_mean"], q.reshape(-1, 7).mean(0))
    np.testing.assert_allclose(n["joint_std"], q.reshape(-1, 7).std(0))


def test_fsspec_url_store():
    cols, _ = make_columns(np.random.default_rng(3))
    url = "memory://seeder-test/d.zarr"
    write(url, cols)
    ds = open_dataset(url)
    assert validate_structure(ds) == [] and ds.n_problems == 18
    with pytest.raises(FileExistsError, match="exists; pass --overwrite"):
        write(url, cols)


def test_reader_gives_the_same_rows_with_and_without_its_cache(dataset, monkeypatch):
    path, _, _ = dataset
    cached = open_dataset(str(path))
    monkeypatch.setattr("datagen.store.dataset.CACHE_BYTES", 0)  # every read an item read
    direct = open_dataset(str(path))
    for j in (0, 7, 17):
        a, b = cached.problem(j), direct.problem(j)
        assert np.array_equal(a.goal_ik, b.goal_ik) and np.array_equal(a.start_q, b.start_q)
        assert np.array_equal(cached.trajectory(j).q, direct.trajectory(j).q)
        assert [v.depth.tobytes() for v in cached.views_of(j)] == [v.depth.tobytes() for v in direct.views_of(j)]
    cached.problem(0).start_q[:] = 99  # a caller's write does not reach the cache
    assert cached.problem(0).start_q[0] != 99


def test_the_docs_list_every_array_with_its_attributes():
    """docs/dataset.md gives each array's dtype, ``units`` and ``description`` attributes as the writer stores
    them, and the root's ``conventions`` and ``integrity``."""
    doc = open(os.path.join(os.path.dirname(__file__), "..", "docs", "dataset.md")).read()
    for name, spec in ARRAYS.items():
        units = f" {spec.units} " if spec.units else " "
        assert f"| `{name}` |" in doc and f"| {spec.dtype} |{units}| {spec.description} |" in doc, name
    assert f"`\"{CONVENTIONS}\"`" in doc and f"`\"{INTEGRITY}\"`" in doc
