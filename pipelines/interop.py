"""Problem sets from other tools as seeder datasets, and seeder datasets as those tools' files.

Import (MπNet HDF5, robometrics YAML, MoveIt scene / request YAML): the file's scenes and problems
(broken input refused: :func:`datagen.interop.checked`), ground-truth collision and joint-limit flags
for each start and goal (kept and flagged, never dropped), depth views rendered by the pipeline's own
:func:`render.scene_views.render_scene`, written by :class:`datagen.store.dataset.DatasetWriter` with six
extra per-problem arrays (:func:`extra_arrays`). Imported
problems have no expert solution: their ``problems/trajectory`` is the file's own solution resampled
to 32 waypoints (MπNet), or the straight joint-space line start → ``goal_q`` (robometrics, MoveIt),
at the smallest uniform dt meeting the limits; the array's ``source`` attribute says which. Export
writes a dataset's problems (and trajectories, resampled to MπNet's 50 steps) in any of them.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from datagen import package_version
from datagen.interop import LIMIT_SLACK, ImportedSet, checked
from datagen.store.dataset import (
    SCHEMA,
    VERSION,
    DatasetWriter,
    Spec,
    check_target,
    depth_to_mm,
    normalization,
    robot_attrs,
)
from datagen.store.splits import SPLIT_OR_ALL, SPLITS
from datagen.world.types import T_WAYPOINTS
from pipelines.config import RenderConfig, to_dict

FORMATS = ("mpinets", "robometrics", "moveit")
# Spawn keys under the import seed: one stream per (purpose, scene or problem).
_RENDER_KEY, _IK_KEY = 0, 1


def extra_arrays(labels: list[str]) -> dict[str, Spec]:
    """The per-problem arrays an imported store adds to the schema (``labels``: the set names)."""
    return {"problems/label": Spec("int32", (), tuple(labels)),
            "problems/start_collides": Spec("bool", ()),
            "problems/goal_collides": Spec("bool", ()),
            "problems/start_outside_limits": Spec("bool", ()),
            "problems/goal_outside_limits": Spec("bool", ()),
            "problems/source_row": Spec("int32", ())}


@dataclass(frozen=True)
class ImportSummary:
    """What an import wrote: counts, problems per label, flagged ends, views (and problems without one,
    per label)."""

    out: str
    problems: int
    scenes: int
    per_label: dict[str, int]
    start_collides: int
    goal_collides: int
    start_outside: int
    goal_outside: int
    views: int
    no_view: int
    no_view_per_label: dict[str, int]
    no_line_of_sight: int  # of no_view: no view rendered shows the goal (the others: seen, not kept)
    renders: int
    trajectory_source: str
    render_backend: str

    def lines(self) -> list[str]:
        return [f"{self.problems} problems on {self.scenes} scenes -> {self.out}",
                "per label: " + ", ".join(f"{k} {v}" for k, v in self.per_label.items()),
                f"flagged (kept): start collides {self.start_collides}, goal collides {self.goal_collides} "
                "(ground truth; the fixed base resting on a mount is not a collision); outside the joint "
                f"limits by < {LIMIT_SLACK} rad: start {self.start_outside}, goal {self.goal_outside}",
                f"views kept: {self.views} of {self.renders} rendered ({self.render_backend}); problems with no "
                f"view showing the goal: {self.no_view}" + (f" ({self.no_line_of_sight} seen by no view rendered; "
                + ", ".join(f"{k} {v}" for k, v in self.no_view_per_label.items() if v) + ")" if self.no_view else ""),
                f"problems/trajectory: {self.trajectory_source}"]


# ------------------------------------------------------------------------------------ reading
def read_set(fmt: str, path: str, solutions: str = "global_solutions") -> ImportedSet:
    """The scenes and problems of a file in ``fmt`` (one of FORMATS; ``moveit``: a folder or a
    ``.tar.bz2``); FormatError if malformed or broken (:func:`datagen.interop.checked`)."""
    from datagen.interop.moveit import read_moveit
    from datagen.interop.mpinets import read_mpinets
    from datagen.interop.robometrics import read_robometrics

    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if fmt == "moveit":
        if not os.path.exists(path):
            raise FileNotFoundError(f"no folder or .tar.bz2 at {path}")
        data = read_moveit(path)
    elif not os.path.isfile(path):
        raise FileNotFoundError(f"no file at {path}")
    else:
        data = read_mpinets(path, solutions) if fmt == "mpinets" else read_robometrics(path)
    if not data.problems:
        raise ValueError(f"{path}: no problems in the file")
    return checked(data, path)


def by_scene(data: ImportedSet) -> tuple[ImportedSet, np.ndarray]:
    """Problems stably sorted by scene (the store's order) and ``rows (P,)``: each one's row in the file."""
    rows = np.argsort([p.scene for p in data.problems], kind="stable")
    traj = None if data.trajectories is None else data.trajectories[rows]
    return ImportedSet(data.scenes, [data.problems[i] for i in rows], [data.labels[i] for i in rows], traj), rows


def fill_goal_ik(data: ImportedSet, seed: int, robot=None) -> ImportedSet:
    """Problems without goal configurations (robometrics ``goal_ik`` empty) get IK solutions, free in
    ground truth where one exists; a pose no IK reaches is a one-line ValueError."""
    from datagen.collision.groundtruth import GroundTruthChecker
    from datagen.robot.ik import solve_ik
    from datagen.robot.model import default_robot

    robot = robot or default_robot()
    problems = list(data.problems)
    for j, p in enumerate(problems):
        if len(p.goal_ik):
            continue
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_IK_KEY, j)))
        ik = solve_ik(robot, p.goal_pose, rng, valid=GroundTruthChecker(data.scenes[p.scene], robot)
                      .config_free)
        if not len(ik):
            ik = solve_ik(robot, p.goal_pose, rng)
        if not len(ik):
            raise ValueError(f"{data.labels[j]} problem {j}: no IK solution reaches the goal pose")
        problems[j] = replace(p, goal_q=ik[0], goal_ik=ik)
    return replace(data, problems=problems)


# ---------------------------------------------------------------------------------- the parts
def end_collisions(data: ImportedSet, robot=None) -> np.ndarray:
    """Ground truth at each problem's start and ``goal_q``: ``(P, 2)`` bool, columns (start, goal)."""
    from datagen.collision.groundtruth import GroundTruthChecker
    from datagen.robot.model import default_robot

    robot = robot or default_robot()
    P = len(data.problems)
    collides = np.zeros((P, 2), bool)
    scene_of = np.array([p.scene for p in data.problems])
    for s in np.unique(scene_of):
        mine = np.flatnonzero(scene_of == s)
        q = np.stack([[data.problems[j].start_q, data.problems[j].goal_q] for j in mine])  # (n, 2, 7)
        checker = GroundTruthChecker(data.scenes[s], robot)
        collides[mine] = ~checker.config_free(q.reshape(-1, 7)).reshape(-1, 2)
    return collides


def outside_limits(data: ImportedSet, robot=None) -> np.ndarray:
    """Each problem's start and goal (any ``goal_ik`` row) outside the joint limits (beyond the
    validator's float32 tolerance): ``(P, 2)`` bool, columns (start, goal)."""
    from datagen.collision.groundtruth import POSITION_TOL
    from datagen.robot.model import default_robot

    lim = (robot or default_robot()).limits
    return np.array([[not lim.within(p.start_q, POSITION_TOL), not lim.within(p.goal_ik, POSITION_TOL).all()]
                     for p in data.problems], bool).reshape(-1, 2)


def seed_trajectories(data: ImportedSet, robot=None) -> tuple[np.ndarray, np.ndarray]:
    """``problems/trajectory`` of imported problems: ``(q (P, 32, 7), dt (P,))``.

    The file's trajectories resampled to 32 waypoints where it has them, else the straight line
    start → ``goal_q``; ``dt`` the smallest uniform step meeting velocity, acceleration and jerk limits
    (not clamped above, so the limits always hold).
    """
    from datagen.interop.mpinets import resample
    from datagen.planning.timing import DT_BOUNDS, choose_dt
    from datagen.robot.model import default_robot

    robot = robot or default_robot()
    if data.trajectories is not None:
        q = np.stack([resample(t, T_WAYPOINTS) for t in data.trajectories])
    else:
        ends = np.stack([[p.start_q, p.goal_q] for p in data.problems]).reshape(-1, 2, 7)
        q = np.stack([resample(e, T_WAYPOINTS) for e in ends]).reshape(-1, T_WAYPOINTS, 7)
    return q, np.asarray(choose_dt(q, robot.limits, bounds=(DT_BOUNDS[0], np.inf)), float).reshape(-1)


def render_views(data: ImportedSet, rc: RenderConfig, seed: int, progress=None) -> dict[str, np.ndarray]:
    """Each scene's kept views (as our render stage keeps them) and per problem the views showing its goal:
    ``views/*`` arrays and ``problems/views (P, rc.max_views)`` (store indices, -1 padded), besides
    ``unseen (P,)`` (no view rendered shows the goal), ``renders`` (views rendered) and ``backend``, which
    are not store arrays. ``progress(done, total)`` is told after each scene."""
    from render.scene_views import render_scene, view_renderer

    scene_of = np.array([p.scene for p in data.problems])
    goals = np.stack([p.goal_pose[:3] for p in data.problems]).reshape(-1, 3)
    views_of = np.full((len(scene_of), rc.max_views), -1, np.int32)
    unseen = np.zeros(len(scene_of), bool)
    renders = 0
    view_scene, depth, Ks, Ts = [], [], [], []
    used = np.unique(scene_of)
    for done, s in enumerate(used, 1):
        mine = np.flatnonzero(scene_of == s)
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_RENDER_KEY, int(s))))
        sv = render_scene(data.scenes[s], goals[mine], rng, resolution=rc.resolution, max_views=rc.max_views,
                          tol=rc.tol)
        views_of[mine] = np.where(sv.problem_views >= 0, sv.problem_views + len(view_scene), -1)
        unseen[mine] = sv.unseen
        renders += sv.renders
        for v in sv.views:
            view_scene.append(int(s))
            depth.append(depth_to_mm(v.depth))
            Ks.append(v.K)
            Ts.append(v.T_base_cam)
        if progress is not None:
            progress(done, len(used))
    n = rc.resolution
    return {"views/scene": np.array(view_scene, np.int32), "views/depth": np.array(depth, np.uint16).reshape(-1, n, n),
            "views/K": np.array(Ks, float).reshape(-1, 3, 3), "views/T_base_cam": np.array(Ts, float).reshape(-1, 4, 4),
            "problems/views": views_of, "unseen": unseen, "renders": renders,
            "backend": view_renderer(rc.resolution).backend}


# --------------------------------------------------------------------------------------- import
def import_set(fmt: str, path: str, out: str, solutions: str = "global_solutions", split: str = "test",
               seed: int = 0, render: RenderConfig = RenderConfig(), overwrite: bool = False,
               progress=None) -> ImportSummary:
    """Read ``path`` (format ``fmt``), flag, render, and write the store ``out``; all scenes in ``split``.

    ``progress(done, total)`` is told after each scene rendered.
    """
    from datagen.store.dataset import scenes_to_columns

    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}: expected one of {', '.join(SPLITS)}")
    check_target(out, overwrite)  # before reading and rendering, not only when writing
    data, rows = by_scene(fill_goal_ik(read_set(fmt, path, solutions), seed))
    source = f"file {solutions} resampled to {T_WAYPOINTS}" if data.trajectories is not None else \
        f"straight line start -> goal_q, {T_WAYPOINTS} waypoints"
    collides, outside = end_collisions(data), outside_limits(data)
    traj, dt = seed_trajectories(data)
    S, P = len(data.scenes), len(data.problems)
    views = render_views(data, render, seed, progress)
    backend, unseen, renders = str(views.pop("backend")), views.pop("unseen"), int(views.pop("renders"))
    names = list(dict.fromkeys(data.labels))
    per_label = dict(Counter(data.labels))
    no_view = views["problems/views"].max(axis=1) < 0
    no_view_per_label = {k: int(np.sum(no_view & (np.array(data.labels) == k))) for k in per_label}
    gmax = max(len(p.goal_ik) for p in data.problems)
    goal_ik = np.zeros((P, gmax, 7))
    for j, p in enumerate(data.problems):
        goal_ik[j, : len(p.goal_ik)] = p.goal_ik
    summary = ImportSummary(out=out, problems=P, scenes=S, per_label=per_label,
                            start_collides=int(collides[:, 0].sum()), goal_collides=int(collides[:, 1].sum()),
                            start_outside=int(outside[:, 0].sum()), goal_outside=int(outside[:, 1].sum()),
                            views=len(views["views/scene"]),
                            no_view=int(no_view.sum()), no_view_per_label=no_view_per_label,
                            no_line_of_sight=int(unseen.sum()), renders=renders,
                            trajectory_source=source, render_backend=backend)
    cols = {f"scenes/{k}": v for k, v in scenes_to_columns(data.scenes).items()}
    cols["scenes/split"] = np.full(S, SPLITS.index(split), np.int8)
    attrs = {"schema": SCHEMA, "version": VERSION, "robot": robot_attrs(),
             "config": {"import": {"format": fmt, "file": os.path.abspath(path), "solutions": solutions
                                   if fmt == "mpinets" else None, "split": split},
                        "render": to_dict(render)},
             "seed": seed, "package_version": package_version(),
             "counts": {"scenes": S, "problems": P, "views": summary.views, "per_label": per_label,
                        "start_collides": summary.start_collides, "goal_collides": summary.goal_collides,
                        "start_outside_limits": summary.start_outside, "goal_outside_limits": summary.goal_outside,
                        "no_view": summary.no_view, "no_view_per_label": no_view_per_label},
             "render_backend": backend,
             "normalization": normalization(traj if split == "train" else np.zeros((0, T_WAYPOINTS, 7))),
             "trajectory_source": source}
    writer = DatasetWriter(out, {"scenes": S, "problems": P, "views": summary.views},
                           {"K": cols["scenes/cuboid_centers"].shape[1], "C": cols["scenes/cylinder_centers"].shape[1],
                            "G": gmax, "M": render.max_views, "H": render.resolution, "W": render.resolution},
                           attrs, overwrite=overwrite, extra=extra_arrays(names))
    try:
        writer.root["problems/trajectory"].attrs["source"] = source
        writer.append({**cols, **views,
                       "problems/scene": np.array([p.scene for p in data.problems], np.int32),
                       "problems/origin": np.zeros(P, np.int8),  # "base": a set's problems are its own
                       "problems/start_q": np.stack([p.start_q for p in data.problems]),
                       "problems/goal_pose": np.stack([p.goal_pose for p in data.problems]),
                       "problems/goal_q": np.stack([p.goal_q for p in data.problems]),
                       "problems/goal_ik": goal_ik,
                       "problems/n_goal_ik": np.array([len(p.goal_ik) for p in data.problems], np.int32),
                       "problems/trajectory": traj.astype(np.float32), "problems/dt": dt,
                       "problems/graph_planner": np.zeros(P, bool), "problems/solve_time": np.zeros(P, np.float32),
                       "problems/iterations": np.zeros(P, np.int32),
                       "problems/label": np.array([names.index(x) for x in data.labels], np.int32),
                       "problems/start_collides": collides[:, 0], "problems/goal_collides": collides[:, 1],
                       "problems/start_outside_limits": outside[:, 0], "problems/goal_outside_limits": outside[:, 1],
                       "problems/source_row": rows.astype(np.int32)})
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return summary


# --------------------------------------------------------------------------------------- export
def dataset_set(ds, split: str = "all") -> ImportedSet:
    """A dataset's problems of ``split`` (or ``all``) as an :class:`ImportedSet` with its trajectories.

    Labels: the stored set names of an imported store (``problems/label``), else the scene kind.
    Scenes are renumbered to those the problems use.
    """
    if split == "all":
        idx = np.arange(ds.n_problems)
    else:
        idx = ds.problems_in_split(split)
    if len(idx) == 0:
        raise ValueError(f"{ds.path}: no problems in split {split!r}")
    used = np.unique(ds.problem_scene[idx])
    renumber = {int(s): k for k, s in enumerate(used)}
    problems = [replace(p, scene=renumber[p.scene]) for p in (ds.problem(int(j)) for j in idx)]
    if "problems/label" in ds.root:
        names = list(ds.root["problems/label"].attrs["labels"])
        labels = [names[c] for c in ds.root["problems/label"][...][idx]]
    else:
        labels = [ds.problem_kind(int(j)) for j in idx]
    traj = ds["problems/trajectory"][...][idx].astype(np.float64)
    return ImportedSet([ds.scene(int(s)) for s in used], problems, labels, traj)


EXPORT_KINDS = {"mpinets": "an HDF5 file with MπNets' scene_type and problem_type datasets",
                "robometrics": "a YAML file mapping labels to lists of problems",
                "moveit": "a folder of sceneNNNN.yaml / requestNNNN.yaml files"}


def is_export(fmt: str, path: str) -> bool:
    """Whether ``path`` looks like what an export in ``fmt`` writes (:data:`EXPORT_KINDS`), the only thing
    ``--overwrite`` replaces; a link is never one."""
    import h5py
    import yaml

    from datagen.interop.moveit import only_problem_files

    if os.path.islink(path):
        return False
    if fmt == "moveit":
        return os.path.isdir(path) and only_problem_files(path)
    if not os.path.isfile(path):
        return False
    if fmt == "mpinets":
        if not h5py.is_hdf5(path):
            return False
        with h5py.File(path, "r") as f:
            return "scene_type" in f and "problem_type" in f
    try:
        with open(path, encoding="utf-8") as fh:
            doc = yaml.load(fh, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except (yaml.YAMLError, UnicodeDecodeError):
        return False
    return isinstance(doc, dict) and bool(doc) and all(isinstance(v, list) for v in doc.values())


def export_set(dataset: str, fmt: str, out: str, frame: str = "right_gripper", solutions: str = "global_solutions",
               split: str = "all", overwrite: bool = False) -> int:
    """Write ``dataset``'s problems of ``split`` to ``out`` in ``fmt``; returns the number written.

    The file (``moveit``: the folder, one sub-folder per label of an imported store) is written under a
    temporary name and renamed, so ``out`` is never half-written.
    """
    import shutil

    from datagen.interop.moveit import write_moveit
    from datagen.interop.mpinets import write_mpinets
    from datagen.interop.robometrics import write_robometrics
    from datagen.store.dataset import open_dataset

    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if split not in SPLIT_OR_ALL:
        raise ValueError(f"unknown split {split!r}: expected one of {', '.join(SPLIT_OR_ALL)}")
    if os.path.exists(out) and not overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
    if os.path.lexists(out) and not is_export(fmt, out):  # --overwrite never deletes a user's other files
        raise FileExistsError(f"{out} is not {EXPORT_KINDS[fmt]}; not replacing it")
    ds = open_dataset(dataset)
    data = dataset_set(ds, split)
    folder = os.path.dirname(os.path.abspath(out))
    os.makedirs(folder, exist_ok=True)
    tmp = os.path.join(folder, f".{os.path.basename(os.path.abspath(out))}.tmp-{os.getpid()}")
    try:
        if fmt == "mpinets":
            write_mpinets(tmp, data, solutions)
        elif fmt == "robometrics":
            write_robometrics(tmp, data, frame)
        else:
            write_moveit(tmp, data, by_label="problems/label" in ds.root)
            if os.path.isdir(out):
                shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if os.path.isdir(tmp):
            shutil.rmtree(tmp)
        elif os.path.exists(tmp):
            os.remove(tmp)
    return len(data.problems)
