"""The dataset format: a sharded zarr v3 store of scenes, solved problems and depth views.

One schema table (:data:`ARRAYS`) drives the writer, the reader and the validator, so the three
cannot drift apart. Every array is chunked and sharded along axis 0 only and written in
shard-aligned blocks (unaligned writes re-encode whole shards). Enumerations are integer codes
whose labels live in the array's ``labels`` attribute. ``docs/dataset.md`` documents each array.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
from dataclasses import dataclass

import numpy as np

from datagen.store.splits import SPLITS
from datagen.world.scene import KINDS, Scene
from datagen.world.types import ORIGINS, T_WAYPOINTS, Problem, Trajectory, View

SCHEMA = "seeder-dataset"
VERSION = 1
DEPTH_SCALE = 1000.0  # stored depth unit: millimetres per metre
GROUPS = ("scenes", "problems", "views")
# Scene kind codes: our families, then ``external`` for imported scenes of other families.
SCENE_KINDS = KINDS + ("external",)
# An imported store's flags of problems kept with an end outside the joint limits (pipelines.interop).
FLAGGED_OUTSIDE_LIMITS = ("problems/start_outside_limits", "problems/goal_outside_limits")


@dataclass(frozen=True)
class Spec:
    """One array: ``dtype`` and trailing shape; a str dimension is sized by the data (padding).

    ``units`` and ``description`` are written as the array's attributes, so a store read with plain
    zarr explains itself (``units`` is empty for codes, counts and row indices)."""

    dtype: str
    tail: tuple
    labels: tuple[str, ...] | None = None
    units: str = ""
    description: str = ""


QUAT = "orientation quaternion w, x, y, z"
# Rows: scenes/* have S rows, problems/* P rows, views/* V rows.
ARRAYS: dict[str, Spec] = {
    "scenes/kind": Spec("int8", (), SCENE_KINDS, description="scene family code; names in attribute labels"),
    "scenes/split": Spec("int8", (), SPLITS, description="split code from a hash of (seed, scene index), 8/1/1 "
                         "train/val/test per block of 10 scenes; names in attribute labels"),
    "scenes/n_cuboids": Spec("int32", (), description="real cuboid count (rows beyond it are zero padding)"),
    "scenes/n_cylinders": Spec("int32", (), description="real cylinder count (rows beyond it are zero padding)"),
    "scenes/cuboid_centers": Spec("float32", ("K", 3), units="m", description="box centre x, y, z, base frame "
                                  "panda_link0"),
    "scenes/cuboid_dims": Spec("float32", ("K", 3), units="m", description="box full side lengths"),
    "scenes/cuboid_quats": Spec("float32", ("K", 4), description=f"box {QUAT}, base frame"),
    "scenes/cylinder_centers": Spec("float32", ("C", 3), units="m", description="cylinder centre x, y, z, base "
                                    "frame; its axis is its frame's z"),
    "scenes/cylinder_radii": Spec("float32", ("C",), units="m", description="cylinder radius"),
    "scenes/cylinder_heights": Spec("float32", ("C",), units="m", description="cylinder full height"),
    "scenes/cylinder_quats": Spec("float32", ("C", 4), description=f"cylinder {QUAT}, base frame"),
    "problems/scene": Spec("int32", (), description="row in scenes/"),
    "problems/origin": Spec("int8", (), ORIGINS, description="how the problem was sampled (3N per scene); names "
                            "in attribute labels"),
    "problems/start_q": Spec("float64", (7,), units="rad", description="start configuration, joints 1-7"),
    "problems/goal_pose": Spec("float64", (7,), units="m, 1", description=f"goal of panda_hand: x, y, z [m] then "
                               f"{QUAT}, base frame"),
    "problems/goal_q": Spec("float64", (7,), units="rad", description="the goal IK solution the problem was made "
                            "with"),
    "problems/goal_ik": Spec("float64", ("G", 7), units="rad", description="collision-free goal IK solutions, the "
                             "first n_goal_ik rows valid (row 0 == goal_q)"),
    "problems/n_goal_ik": Spec("int32", (), description="valid rows of goal_ik"),
    "problems/trajectory": Spec("float32", (T_WAYPOINTS, 7), units="rad", description="expert waypoints at a "
                                "uniform time step dt; waypoint 0 == start_q"),
    "problems/dt": Spec("float64", (), units="s", description="time step between trajectory waypoints"),
    "problems/graph_planner": Spec("bool", (), description="the optimizer needed BIT* seeds"),
    "problems/solve_time": Spec("float32", (), units="s", description="expert wall time (a measurement: differs "
                                "between runs)"),
    "problems/iterations": Spec("int32", (), description="optimizer iterations spent"),
    "problems/views": Spec("int32", ("M",), description="rows of views/ whose image shows this goal; -1 = none"),
    "views/scene": Spec("int32", (), description="row in scenes/"),
    "views/depth": Spec("uint16", ("H", "W"), units="mm", description="z-depth of the scene without the robot; "
                        "0 = no return"),
    "views/K": Spec("float64", (3, 3), units="px", description="pinhole intrinsics; pixel centres at integer "
                    "coordinates"),
    "views/T_base_cam": Spec("float64", (4, 4), units="m", description="camera-to-base transform (translation "
                             "in m); OpenCV camera axes: x right, y down, z forward"),
}
# Root attribute ``conventions``: what every array shares, for a reader without the docs.
CONVENTIONS = ("units metres, radians, seconds; quaternions w, x, y, z; poses x, y, z + quaternion; base frame "
               "panda_link0; cameras OpenCV (x right, y down, z forward); rows sorted by scene; padding is zeros, "
               "n_* arrays give real counts; integer codes name their values in attribute labels; "
               "S scenes, P problems (solved only), V views; docs/dataset.md")
# Root attribute ``integrity`` of stores whose every chunk carries a CRC32C and every shard is written
# (even all-zero ones): a flipped byte fails its read, and a shard file missing is a defect, not zeros.
INTEGRITY = "crc32c per chunk; all shards written"
# Arrays that measure the machine rather than the data: not part of the reproducibility contract.
MEASURED = ("problems/solve_time",)
CACHE_BYTES = 64 << 20  # per-array limit for the reader's whole-array cache


class DatasetError(ValueError):
    """A store that does not follow the schema."""


# ---------------------------------------------------------------------------------------- splits
def scene_split(seed: int, index: np.ndarray) -> np.ndarray:
    """Split code (index into SPLITS) of scenes ``index (S,)`` generated from ``seed`` -> ``(S,)`` int8.

    Each block of 10 consecutive scene indices is permuted by a hash of (seed, block): 8 train,
    1 val, 1 test. Exact 80/10/10 proportions, and a scene's split never depends on the count.
    """
    index = np.asarray(index, dtype=np.int64)
    out = np.empty(index.shape, np.int8)
    codes = np.array([0] * 8 + [1, 2], np.int8)
    for block in np.unique(index // 10):
        digest = hashlib.sha256(f"seeder-split:{int(seed)}:{int(block)}".encode()).digest()
        perm = np.random.default_rng(np.frombuffer(digest[:16], np.uint32)).permutation(10)
        sel = index // 10 == block
        out[sel] = codes[perm[index[sel] % 10]]
    return out


# ------------------------------------------------------------------------- scene <-> columns
def scenes_to_columns(scenes: list[Scene], n_cuboids: int | None = None, n_cylinders: int | None = None,
                      dtype=np.float32) -> dict[str, np.ndarray]:
    """Scenes as zero-padded column arrays keyed by the ``scenes/`` names (without the prefix).

    Padding is to ``n_cuboids`` / ``n_cylinders`` (default: the largest scene). ``kind`` is an
    int8 code into SCENE_KINDS; geometry is ``dtype`` (the store's float32 by default). Returns e.g.
    ``cuboid_centers (S, K, 3)``.
    """
    K = max([s.n_cuboids for s in scenes], default=0) if n_cuboids is None else n_cuboids
    C = max([s.n_cylinders for s in scenes], default=0) if n_cylinders is None else n_cylinders
    S = len(scenes)
    out = {
        "kind": np.array([SCENE_KINDS.index(s.kind) for s in scenes], np.int8),
        "n_cuboids": np.array([s.n_cuboids for s in scenes], np.int32),
        "n_cylinders": np.array([s.n_cylinders for s in scenes], np.int32),
        "cuboid_centers": np.zeros((S, K, 3), dtype),
        "cuboid_dims": np.zeros((S, K, 3), dtype),
        "cuboid_quats": np.zeros((S, K, 4), dtype),
        "cylinder_centers": np.zeros((S, C, 3), dtype),
        "cylinder_radii": np.zeros((S, C), dtype),
        "cylinder_heights": np.zeros((S, C), dtype),
        "cylinder_quats": np.zeros((S, C, 4), dtype),
    }
    for i, s in enumerate(scenes):
        if s.n_cuboids > K or s.n_cylinders > C:
            raise ValueError(f"scene {i} has {s.n_cuboids} cuboids / {s.n_cylinders} cylinders, "
                             f"more than the padding {K} / {C}")
        for name in ("cuboid_centers", "cuboid_dims", "cuboid_quats"):
            out[name][i, : s.n_cuboids] = getattr(s, name)
        for name in ("cylinder_centers", "cylinder_radii", "cylinder_heights", "cylinder_quats"):
            out[name][i, : s.n_cylinders] = getattr(s, name)
    return out


def scene_from_columns(cols: dict[str, np.ndarray], i: int) -> Scene:
    """Scene ``i`` of column arrays as made by :func:`scenes_to_columns` (padding removed; float64)."""
    k, c = int(cols["n_cuboids"][i]), int(cols["n_cylinders"][i])
    return Scene(
        kind=SCENE_KINDS[int(cols["kind"][i])],
        cuboid_centers=np.asarray(cols["cuboid_centers"][i][:k], np.float64),
        cuboid_dims=np.asarray(cols["cuboid_dims"][i][:k], np.float64),
        cuboid_quats=np.asarray(cols["cuboid_quats"][i][:k], np.float64),
        cylinder_centers=np.asarray(cols["cylinder_centers"][i][:c], np.float64),
        cylinder_radii=np.asarray(cols["cylinder_radii"][i][:c], np.float64),
        cylinder_heights=np.asarray(cols["cylinder_heights"][i][:c], np.float64),
        cylinder_quats=np.asarray(cols["cylinder_quats"][i][:c], np.float64),
    )


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """Metric depth ``(..., H, W)`` [m] (0 or non-finite = no return) -> uint16 millimetres."""
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0) * DEPTH_SCALE
    return np.clip(np.rint(d), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def depth_from_mm(mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres ``(..., H, W)`` -> float32 metres (0 stays 0 = no return)."""
    return mm.astype(np.float32) * np.float32(1.0 / DEPTH_SCALE)


# ---------------------------------------------------------------------------------------- writer
@dataclass(frozen=True)
class Layout:
    """Rows per inner chunk and per shard for each group (axis 0 only); blosc-zstd level."""

    chunk_rows: int = 256
    shard_rows: int = 4096
    view_chunk_rows: int = 4
    view_shard_rows: int = 64
    clevel: int = 3

    def rows(self, group: str) -> tuple[int, int]:
        return (self.view_chunk_rows, self.view_shard_rows) if group == "views" else \
            (self.chunk_rows, self.shard_rows)


def is_local(path: str) -> bool:
    """Whether store ``path`` is on this machine's filesystem: a plain path or a ``file://`` URL."""
    return "://" not in str(path) or str(path).startswith("file://")


def local_path(path: str) -> str:
    """The filesystem path of local store ``path`` (its ``file://`` prefix removed)."""
    return str(path)[len("file://"):] if str(path).startswith("file://") else str(path)


def store_bytes(path: str) -> int:
    """Bytes on disk of a local store or folder (a path or ``file://`` URL; 0 for remote URLs)."""
    if not is_local(path):
        return 0
    path = local_path(path)
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)


def check_writable(folder: str, store: str | None = None) -> None:
    """Create ``folder`` and the parent folder of ``store`` and prove we can write there, else a
    one-line PermissionError."""
    targets = [folder]
    if store is not None and is_local(store):
        targets.append(os.path.dirname(os.path.abspath(local_path(store))))
    for path in targets:
        if "://" in path:
            continue  # remote stores report their own errors
        try:
            os.makedirs(path, exist_ok=True)
            probe = os.path.join(path, f".write-test-{os.getpid()}")
            with open(probe, "w"):
                pass
            os.remove(probe)
        except OSError as e:
            raise PermissionError(f"cannot write to {path}: {e.strerror or e}") from None


def _protected(path: str) -> str | None:
    """Why local ``path`` must never be replaced (the root, the home folder, the working folder or one
    of its parents), or None."""
    real, cwd = os.path.realpath(path), os.path.realpath(os.getcwd())
    if real == os.path.realpath(os.sep):
        return "the filesystem root"
    if real == os.path.realpath(os.path.expanduser("~")):
        return "the home folder"
    if cwd == real or cwd.startswith(real.rstrip(os.sep) + os.sep):
        return "the working folder or a parent of it"
    return None


def is_store(path: str) -> bool:
    """Whether ``path`` (local or fsspec URL) is a zarr group whose root attribute ``schema`` is ours."""
    import zarr

    try:
        return zarr.open_group(str(path), mode="r").attrs.get("schema") == SCHEMA
    except Exception:  # noqa: BLE001 - whatever fails to open as a group is no store of ours
        return False


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # someone else's process: alive
        return True
    return True


def remove_stale_temporaries(path: str) -> list[str]:
    """Remove the ``<path>.tmp-<pid>`` stores that writers killed midway left beside the local store
    ``path`` (their process is gone; a live writer's is kept), returning them. Never touches
    ``<path>.old-<pid>``, which may be the only copy of a replaced store."""
    final = os.path.abspath(local_path(path))
    folder, stem = os.path.dirname(final), os.path.basename(final) + ".tmp-"
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        pid = name[len(stem):]
        if name.startswith(stem) and pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            shutil.rmtree(os.path.join(folder, name), ignore_errors=True)
            removed.append(os.path.join(folder, name))
    return removed


def check_store_path(path: str, flag: str = "--out") -> None:
    """Refuse, before any work, a store path that cannot be one: empty (it would resolve to the working
    folder), or local with a parent that exists and is not a folder. A one-line ValueError."""
    if not isinstance(path, str) or not path.strip():
        raise ValueError(f"{flag} must name a dataset store (a path such as data/dataset.zarr, or a URL), "
                         f"got {path!r}")
    if not is_local(path):
        return
    parent = os.path.dirname(os.path.abspath(local_path(path)))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ValueError(f"{flag} {path} cannot be made: {parent} is not a folder")


def check_target(path: str, overwrite: bool) -> bool:
    """Raise a one-line FileExistsError unless a new store may be written at ``path``; returns whether
    an old store is there to be replaced.

    Something at ``path`` is replaced only with ``overwrite``, and only if it is a seeder store
    (:func:`is_store`) that is not the root, the home folder or the working folder (or a parent of it):
    ``--overwrite`` never deletes a user's files.
    """
    import zarr

    check_store_path(path)
    local = is_local(path)
    if local and not os.path.lexists(local_path(path)):
        return False
    if not local:
        try:
            zarr.open(str(path), mode="r")
        except Exception:  # noqa: BLE001 - any failure to open means there is nothing there to protect
            return False
    if not overwrite:
        raise FileExistsError(f"{path} exists; pass --overwrite to replace it")
    if local and (why := _protected(local_path(path))):
        raise FileExistsError(f"{path} is {why}; --overwrite never replaces it")
    if not is_store(path):
        raise FileExistsError(f"{path} is not a seeder dataset store (a zarr group with schema {SCHEMA!r}); "
                              f"--overwrite replaces only those")
    return True


def array_attrs(spec: Spec) -> dict:
    """An array's attributes: ``description``, ``units`` and ``labels`` where the spec has them."""
    attrs = {"description": spec.description, "units": spec.units,
             "labels": list(spec.labels) if spec.labels else None}
    return {k: v for k, v in attrs.items() if v}


class DatasetWriter:
    """Streams blocks of rows into a new store and flushes whole shards as they fill.

    ``rows`` gives the final row count of each group and ``dims`` the padded sizes (K cuboids,
    C cylinders, G goal IK, M views per problem, H x W image);
    :meth:`append` takes ``{array name: block}`` with any number of rows. Local stores are built
    under a temporary name and renamed into place by :meth:`close`, so a store at ``path`` is
    always complete; an old store there (``overwrite``, see :func:`check_target`) is renamed aside
    first and deleted last, so a kill at any moment leaves the old or the new store (or both, one
    under ``<path>.old-<pid>``). fsspec URLs are written in place. ``extra`` declares arrays beyond the schema
    (e.g. ``problems/label`` of imported sets), laid out and appended like the schema's own.
    """

    def __init__(self, path: str, rows: dict[str, int], dims: dict[str, int], attrs: dict,
                 layout: Layout = Layout(), overwrite: bool = False, extra: dict[str, Spec] | None = None):
        import zarr
        from zarr.codecs import BloscCodec, Crc32cCodec

        self.path = str(path)
        check_target(self.path, overwrite)
        if is_local(self.path):
            self._tmp = f"{os.path.abspath(local_path(self.path))}.tmp-{os.getpid()}"
            shutil.rmtree(self._tmp, ignore_errors=True)
            remove_stale_temporaries(self.path)
            target = self._tmp
        else:
            self._tmp, target = None, self.path
        self.root = zarr.open_group(target, mode="w", zarr_format=3)
        self.root.attrs.update({"conventions": CONVENTIONS, "integrity": INTEGRITY, **attrs})
        self._arrays, self._pending, self._written = {}, {}, {}
        self._overwrite = overwrite
        extra = extra or {}
        bad = [n for n in extra if n in ARRAYS or n.split("/")[0] not in GROUPS]
        if bad:
            raise DatasetError(f"extra arrays {', '.join(bad)}: expected new names under {', '.join(GROUPS)}")
        for name, spec in {**ARRAYS, **extra}.items():
            group = name.split("/")[0]
            chunk, shard = layout.rows(group)
            tail = tuple(dims[d] if isinstance(d, str) else d for d in spec.tail)
            inner = tuple(max(1, d) for d in tail)  # a zero-size padding (no cylinders) still needs chunks
            n = rows[group]
            shard = max(1, min(shard, n)) if n else shard
            chunk = max(1, min(chunk, shard))
            shard -= shard % chunk
            arr = self.root.create_array(
                name=name, shape=(n, *tail), dtype=spec.dtype,
                chunks=(chunk, *inner), shards=(shard, *inner), fill_value=0,
                compressors=(BloscCodec(cname="zstd", clevel=layout.clevel, shuffle="bitshuffle"
                                        if spec.dtype == "bool" else "shuffle"), Crc32cCodec()),
                config={"write_empty_chunks": True}, attributes=array_attrs(spec),
            )
            self._arrays[name], self._pending[name], self._written[name] = arr, [], 0

    def append(self, blocks: dict[str, np.ndarray]) -> None:
        for name, block in blocks.items():
            arr = self._arrays[name]
            block = np.asarray(block)
            if block.shape[1:] != arr.shape[1:] or block.dtype != arr.dtype:
                raise DatasetError(f"{name}: block {block.dtype}{block.shape[1:]} does not match "
                                   f"{arr.dtype}{arr.shape[1:]}")
            self._pending[name].append(block)
            self._flush(name, final=False)

    def _flush(self, name: str, final: bool) -> None:
        arr, pending = self._arrays[name], self._pending[name]
        have = sum(len(b) for b in pending)
        shard = arr.shards[0]
        n_full = have if final else have - have % shard
        if n_full == 0:
            return
        data = np.concatenate(pending) if len(pending) > 1 else pending[0]
        start = self._written[name]
        if start + n_full > arr.shape[0]:
            raise DatasetError(f"{name}: more rows than the {arr.shape[0]} declared")
        arr[start:start + n_full] = data[:n_full]
        self._written[name] = start + n_full
        self._pending[name] = [data[n_full:]] if n_full < len(data) else []

    def close(self) -> str:
        for name, arr in self._arrays.items():
            self._flush(name, final=True)
            if self._written[name] != arr.shape[0]:
                raise DatasetError(f"{name}: {self._written[name]} rows written, {arr.shape[0]} declared")
        import warnings

        import zarr

        # every array's metadata (units, descriptions) in the root zarr.json, read in one go. zarr-python
        # warns that v3 has no such extension yet; readers that ignore it read each array's own zarr.json.
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "Consolidated metadata", UserWarning)
            zarr.consolidate_metadata(self.root.store)
        if self._tmp is not None:
            final = os.path.abspath(local_path(self.path))
            if check_target(self.path, self._overwrite):  # again: the build may have taken hours
                aside = f"{final}.old-{os.getpid()}"
                os.replace(final, aside)
                os.replace(self._tmp, final)
                if os.path.islink(aside):  # a link to a store: drop the link, never delete through it
                    os.remove(aside)
                else:
                    shutil.rmtree(aside)
            else:
                os.replace(self._tmp, final)
        return self.path

    def abort(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)


def robot_attrs(robot=None) -> dict:
    """The ``robot`` root attribute: name, URDF hash, end-effector frame, finger width [m]."""
    from datagen.robot.model import EE_LINK, default_robot

    robot = robot or default_robot()
    return {"name": "franka_panda", "urdf_hash": robot.urdf_hash, "ee_frame": EE_LINK,
            "finger_width": robot.finger_width}


def normalization(trajectories: np.ndarray) -> dict:
    """Joint statistics over trajectories ``(P, T, 7)``: ``joint_mean``/``joint_std`` lists of 7 [rad]."""
    q = np.asarray(trajectories, np.float64).reshape(-1, 7)
    if len(q) == 0:
        return {"joint_mean": [0.0] * 7, "joint_std": [1.0] * 7, "n_trajectories": 0}
    return {"joint_mean": q.mean(0).tolist(), "joint_std": q.std(0).tolist(),
            "n_trajectories": int(len(trajectories))}


# ---------------------------------------------------------------------------------------- reader
def index_errors(cols: dict[str, np.ndarray]) -> list[str]:
    """Checks of the codes and indices readers follow, over arrays keyed by name: each labelled array
    in ``cols`` (codes in ``[0, len(labels))``), ``problems/scene`` and ``views/scene`` (into the
    scenes, counted by ``scenes/kind``) and ``problems/views (P, M)`` (into the views, -1 = none).
    One message per defect, naming its first row."""
    S, V = len(cols["scenes/kind"]), len(cols["views/scene"])
    pv = cols["problems/views"]
    if pv.ndim != 2 or len(pv) != len(cols["problems/scene"]):
        return [f"problems/views: shape {pv.shape}, expected ({len(cols['problems/scene'])}, M)"]
    bounds = [(n, 0, len(ARRAYS[n].labels), "codes") for n in cols if n in ARRAYS and ARRAYS[n].labels]
    bounds += [("problems/scene", 0, S, "scenes"), ("views/scene", 0, S, "scenes"), ("problems/views", -1, V, "views")]
    errors = []
    for name, lo, hi, what in bounds:
        x = cols[name]
        bad = (x < lo) | (x >= hi)
        if bad.any():
            row = np.argwhere(bad)[0]
            errors.append(f"{name}: {int(bad.sum())} values outside the {what} [{lo}, {hi}) "
                          f"(row {row[0]}: {x[tuple(row)]})")
    return errors


def _rows_of(sel, n: int) -> range:
    """The axis-0 rows a selection ``sel`` of an array of ``n`` rows reads (all of them where unsure)."""
    first = sel[0] if isinstance(sel, tuple) and sel else sel
    if isinstance(first, slice):
        return range(*first.indices(n))
    if isinstance(first, (int, np.integer)) and not isinstance(first, bool):
        j = int(first) + (n if int(first) < 0 else 0)
        return range(j, j + 1) if 0 <= j < n else range(0)
    return range(n)


class StoredArray:
    """A zarr array of a store, read with errors that say where: a shard that fails to decode (a flipped
    byte fails its CRC32C, a truncated file its codec) raises a one-line :class:`DatasetError` naming the
    store, the array, the shard and its file, instead of the codec's message. Everything else is the zarr
    array's (``shape``, ``dtype``, ``shards``, ``attrs``, ...)."""

    def __init__(self, array, name: str, store: str):
        self._a, self.name, self.store = array, name, store

    def __getattr__(self, attr):
        if attr == "_a" or attr.startswith("__"):  # unpickling (a loader worker's copy): not the array's
            raise AttributeError(attr)
        return getattr(self._a, attr)

    def __len__(self) -> int:
        return len(self._a)

    def __array__(self, dtype=None, copy=None):  # np.asarray(array), as of the zarr array
        return np.asarray(self[...], dtype=dtype)

    def __getitem__(self, sel):
        try:
            return self._a[sel]
        except (IndexError, TypeError, KeyboardInterrupt):  # a bad selection is the caller's
            raise
        except Exception as e:  # noqa: BLE001 - codecs raise ValueError, RuntimeError, OSError, ...
            raise self._read_error(sel, e) from None

    def _read_error(self, sel, e: Exception) -> Exception:
        a = self._a
        rows = _rows_of(sel, a.shape[0]) if a.shape else range(0)
        per = (a.shards or a.chunks)[0] if a.shape else 1
        for k in range(rows.start // per if rows else 0, -(-rows.stop // per) if rows else 0):
            try:
                a[k * per:min((k + 1) * per, a.shape[0])]
            except Exception as shard_error:  # noqa: BLE001 - the shard that fails on its own
                why = (str(shard_error).strip().splitlines() or [type(shard_error).__name__])[0].split(". Stored:")[0]
                file = "/".join([self.name, "c", str(k)] + ["0"] * (len(a.shape) - 1))
                return DatasetError(f"{self.store}: {self.name} shard {k} (rows {k * per}-"
                                    f"{min((k + 1) * per, a.shape[0]) - 1}, file {file}) does not read: {why}; "
                                    f"the store is damaged (`seeder-data validate --full` checks every shard)")
        why = (str(e).strip().splitlines() or [type(e).__name__])[0]
        return DatasetError(f"{self.store}: {self.name} does not read: {type(e).__name__}: {why}")


class Dataset:
    """Read access to a store. Small per-row arrays are held in memory; images are read per item.

    Random single-item reads from a sharded store cost milliseconds; to train, use
    :class:`datagen.store.loader.ShardLoader`, which reads whole shards. Opening refuses a store whose
    in-memory index arrays fail :func:`index_errors` (every later read would trust them), unless
    ``check`` is False, as for the validator, which lists every defect.
    """

    def __init__(self, path: str, check: bool = True):
        import zarr

        self.path = str(path)
        if is_local(self.path) and not os.path.exists(local_path(self.path)):
            raise FileNotFoundError(f"no dataset at {self.path}")
        try:
            self.root = zarr.open_group(self.path, mode="r")
        except Exception as e:  # zarr raises several types for "not a group"
            raise DatasetError(f"{self.path} is not a zarr v3 group: {e}") from None
        if self.root.attrs.get("schema") != SCHEMA:
            raise DatasetError(f"{self.path}: root attribute schema is {self.root.attrs.get('schema')!r}, "
                               f"expected {SCHEMA!r}")
        missing = [n for n in ARRAYS if n not in self.root]
        if missing:
            raise DatasetError(f"{self.path}: missing arrays {', '.join(missing)}")
        self.attrs = dict(self.root.attrs)
        # opening an array reads its metadata: once
        self._arrays = {n: StoredArray(self.root[n], n, self.path) for n in ARRAYS}
        self._cache: dict[str, np.ndarray | None] = {}
        self._scenes = {n.split("/")[1]: self._arrays[n][...] for n in ARRAYS if n.startswith("scenes/")}
        self.problem_scene = self._arrays["problems/scene"][...]
        self.problem_views = self._arrays["problems/views"][...]
        self.view_scene = self._arrays["views/scene"][...]
        if check and (errors := missing_shards(self) or index_errors(self._index_columns())):
            raise DatasetError(f"{self.path} is broken: {errors[0]} (`seeder-data validate` lists every defect)")

    def _index_columns(self) -> dict[str, np.ndarray]:
        """The arrays :func:`index_errors` checks, as held in memory."""
        return {"scenes/kind": self._scenes["kind"], "scenes/split": self._scenes["split"],
                "problems/scene": self.problem_scene, "problems/views": self.problem_views,
                "views/scene": self.view_scene}

    def __getitem__(self, name: str) -> StoredArray:
        """The zarr array ``name`` (e.g. ``"problems/trajectory"``), whose failed reads name their shard
        (:class:`StoredArray`); another array of the group (an imported set's ``problems/label``) too."""
        if name not in self._arrays:
            self._arrays[name] = StoredArray(self.root[name], name, self.path)
        return self._arrays[name]

    def _row(self, name: str, j: int) -> np.ndarray:
        """Row ``j`` of ``name``. Arrays up to CACHE_BYTES are read whole on first use (an item read
        decodes a whole inner chunk anyway); larger ones are read per item."""
        if name not in self._cache:
            arr = self._arrays[name]
            self._cache[name] = arr[...] if arr.nbytes <= CACHE_BYTES else None
        cached = self._cache[name]
        return cached[j].copy() if cached is not None else self._arrays[name][j]  # callers may write

    @property
    def n_scenes(self) -> int:
        return len(self._scenes["kind"])

    @property
    def n_problems(self) -> int:
        return len(self.problem_scene)

    @property
    def n_views(self) -> int:
        return len(self.view_scene)

    def _check(self, j: int, n: int, what: str) -> int:
        if not 0 <= int(j) < n:
            raise IndexError(f"{what} index {j} out of range [0, {n})")
        return int(j)

    def scene(self, i: int) -> Scene:
        return scene_from_columns(self._scenes, self._check(i, self.n_scenes, "scene"))

    def scene_split(self, i: int) -> str:
        return SPLITS[int(self._scenes["split"][self._check(i, self.n_scenes, "scene")])]

    def problem(self, j: int) -> Problem:
        j = self._check(j, self.n_problems, "problem")
        g = int(self._row("problems/n_goal_ik", j))
        return Problem(scene=int(self.problem_scene[j]), start_q=self._row("problems/start_q", j),
                       goal_pose=self._row("problems/goal_pose", j), goal_q=self._row("problems/goal_q", j),
                       goal_ik=self._row("problems/goal_ik", j)[:g],
                       origin=ORIGINS[int(self._row("problems/origin", j))])

    def trajectory(self, j: int) -> Trajectory:
        j = self._check(j, self.n_problems, "problem")
        return Trajectory(q=self._row("problems/trajectory", j).astype(np.float64),
                          dt=float(self._row("problems/dt", j)),
                          graph_planner=bool(self._row("problems/graph_planner", j)))

    def view(self, v: int) -> View:
        v = self._check(v, self.n_views, "view")
        return View(depth=depth_from_mm(self._row("views/depth", v)), K=self._row("views/K", v),
                    T_base_cam=self._row("views/T_base_cam", v))

    def views_of(self, j: int) -> list[View]:
        """The kept views whose image shows problem ``j``'s goal (depth float32 metres)."""
        j = self._check(j, self.n_problems, "problem")
        return [self.view(int(v)) for v in self.problem_views[j] if v >= 0]

    def problem_split(self, j: int) -> str:
        return self.scene_split(int(self.problem_scene[self._check(j, self.n_problems, "problem")]))

    split_of_problem = problem_split

    def problem_kind(self, j: int) -> str:
        s = int(self.problem_scene[self._check(j, self.n_problems, "problem")])
        return SCENE_KINDS[int(self._scenes["kind"][s])]

    def problems_in_split(self, split: str) -> np.ndarray:
        """Indices ``(n,)`` of the problems whose scene is in ``split``."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        code = SPLITS.index(split)
        return np.flatnonzero(self._scenes["split"][self.problem_scene] == code)

    def scene_columns(self) -> dict[str, np.ndarray]:
        """All ``scenes/`` arrays (in memory), keyed without the prefix."""
        return dict(self._scenes)


def missing_shards(ds: Dataset) -> list[str]:
    """One message per array with shard files missing, in a store that writes them all (``INTEGRITY``);
    zarr would read a missing shard as fill zeros. Older stores omit all-zero shards: not checked."""
    if ds.attrs.get("integrity") != INTEGRITY:
        return []
    out = []
    for name in ARRAYS:
        a = ds._arrays[name]
        per_shard = math.prod(s // c for s, c in zip(a.shards, a.chunks))
        want = math.prod(-(-n // s) for n, s in zip(a.shape, a.shards))
        have = a.nchunks_initialized // per_shard  # zarr counts whole shards' chunks
        if have != want:
            out.append(f"{name}: {want - have} of {want} shard files missing")
    return out


def open_dataset(path: str, check: bool = True) -> Dataset:
    """Open a store written by the pipeline; raises a one-line error if it is not one (or, with
    ``check``, if its index arrays are broken: see :class:`Dataset`)."""
    return Dataset(path, check)


# ------------------------------------------------------------------------------------- validator
def validate_structure(ds: Dataset, robot=None) -> list[str]:
    """Schema checks that need no geometry: arrays, dtypes, shapes, NaN, codes, limits, references.

    Returns one message per problem found (empty = valid). Reads every array once, whole.
    """
    from datagen.robot.model import default_robot

    robot = robot or default_robot()
    errors: list[str] = []
    a = ds.attrs
    for key in ("schema", "version", "robot", "config", "seed", "package_version", "counts",
                "render_backend", "normalization"):
        if key not in a:
            errors.append(f"root attribute {key!r} missing")
    if a.get("version") != VERSION:
        errors.append(f"version {a.get('version')!r}, this reader knows {VERSION}")
    errors += missing_shards(ds)
    rows = {g: ds[f"{g}/{'kind' if g == 'scenes' else 'scene'}"].shape[0] for g in GROUPS}
    sizes: dict[str, int] = {}
    data = {}
    structural = False  # shapes or dtypes wrong: the cross-array checks below would not make sense
    for name, spec in ARRAYS.items():
        arr = ds[name]
        group = name.split("/")[0]
        if str(arr.dtype) != spec.dtype:
            errors.append(f"{name}: dtype {arr.dtype}, expected {spec.dtype}")
            structural = True
        if len(arr.shape) != 1 + len(spec.tail) or arr.shape[0] != rows[group]:
            errors.append(f"{name}: shape {arr.shape}, expected ({rows[group]}, {spec.tail})")
            structural = True
            continue
        for d, n in zip(spec.tail, arr.shape[1:]):
            if isinstance(d, str) and sizes.setdefault(f"{group}:{d}", n) != n:
                errors.append(f"{name}: padded dimension {d} is {n}, elsewhere {sizes[f'{group}:{d}']}")
            elif not isinstance(d, str) and d != n:
                errors.append(f"{name}: shape {arr.shape}, expected trailing {spec.tail}")
                structural = True
        if spec.labels and list(arr.attrs.get("labels", [])) != list(spec.labels):
            errors.append(f"{name}: labels {arr.attrs.get('labels')}, expected {list(spec.labels)}")
        if name != "views/depth":
            x = arr[...]
            data[name] = x
            if x.dtype.kind == "f" and not np.all(np.isfinite(x)):
                errors.append(f"{name}: {int(np.sum(~np.isfinite(x)))} NaN/inf values")
    if structural:
        return errors
    S, P, V = rows["scenes"], rows["problems"], rows["views"]
    for n, key in (("scenes/n_cuboids", "cuboid_centers"), ("scenes/n_cylinders", "cylinder_centers")):
        if np.any(data[n] < 0) or np.any(data[n] > data[f"scenes/{key}"].shape[1]):
            errors.append(f"{n}: counts outside [0, padding]")
    errors += index_errors(data)
    if np.any(np.diff(data["problems/scene"]) < 0) or np.any(np.diff(data["views/scene"]) < 0):
        errors.append("problems/scene or views/scene not sorted by scene")
    g = data["problems/n_goal_ik"]
    if np.any(g < 1) or np.any(g > data["problems/goal_ik"].shape[1]):
        errors.append("problems/n_goal_ik: outside [1, padding]")
    traj = data["problems/trajectory"]
    lim = robot.limits
    tol = 1e-5
    # problems an importer kept with an end outside the limits (its flags) are the caller's to report
    kept = np.zeros(P, bool)
    for flag in FLAGGED_OUTSIDE_LIMITS:
        f = ds[flag][...].astype(bool) if flag in ds.root else None
        if f is not None and f.shape == (P,):
            kept |= f
    for name, q in (("start_q", data["problems/start_q"][~kept]), ("goal_q", data["problems/goal_q"][~kept]),
                    ("trajectory", traj[~kept].reshape(-1, 7))):
        bad = ~lim.within(q, tol)
        if np.any(bad):
            errors.append(f"problems/{name}: {int(bad.sum())} configurations outside the joint limits")
    if P and np.max(np.abs(traj[:, 0] - data["problems/start_q"])) > 1e-5:
        errors.append("problems/trajectory: first waypoint differs from start_q")
    if P:
        err = np.linalg.norm(robot.ee_pose(traj[:, -1].astype(np.float64))[:, :3]
                             - data["problems/goal_pose"][:, :3], axis=-1)
        if np.max(err) > 0.005:
            errors.append(f"problems/trajectory: last waypoint misses goal_pose by {np.max(err) * 1e3:.1f} mm "
                          f"(problem {int(np.argmax(err))})")
    if np.any(data["problems/dt"] <= 0):
        errors.append("problems/dt: non-positive time steps")
    pv = data["problems/views"]
    ok = (pv >= 0) & (pv < V)  # indices outside the views are reported by index_errors
    if np.any(data["views/scene"][pv[ok]] != np.broadcast_to(data["problems/scene"][:, None], pv.shape)[ok]):
        errors.append("problems/views: a view of another scene")
    if np.any(np.abs(data["views/T_base_cam"][:, 3] - [0, 0, 0, 1]) > 1e-9):
        errors.append("views/T_base_cam: last row is not [0, 0, 0, 1]")
    counts = a.get("counts", {})
    for key, n in (("scenes", S), ("problems", P), ("views", V)):
        if counts.get(key) != n:
            errors.append(f"attrs counts.{key} = {counts.get(key)}, store has {n}")
    return errors
