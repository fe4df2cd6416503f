"""``seeder-data validate``'s deep checks: ground truth and re-rendering, on top of the schema checks.

The structural checks (:func:`datagen.store.dataset.validate_structure`) need no geometry. Here every
sampled trajectory is re-checked by the exact checker (FCL meshes vs primitives, self-collision,
joint/velocity/acceleration/jerk limits), and every sampled view is re-rendered from its stored
camera: the stored depth must match the re-render and each problem listing the view must see its
goal in it. Imported stores (root attribute ``trajectory_source``) carry placeholder trajectories,
not expert solutions — straight lines that may well collide — so only their views are re-checked.
A problem an importer kept and flagged (an end colliding, or outside the joint limits by less than
:data:`~datagen.interop.LIMIT_SLACK`) is the file's own, not a defect of the store: a warning naming it.
"""

from __future__ import annotations

import numpy as np

from datagen.store.dataset import Dataset, validate_structure
from datagen.store.stats import FLAGS

DEPTH_MEDIAN_TOL = 0.002  # m: stored (mm-rounded) depth vs a fresh render of the same camera
# An imported store's per-problem flags (pipelines.interop.extra_arrays) and what each says.
IMPORT_FLAGS = {f"problems/{f}": f.replace("_", " ") for f in FLAGS}


def set_names(ds: Dataset) -> np.ndarray:
    """``(P,)`` each problem's set: the name an importer kept (``problems/label``), else its scene family."""
    from datagen.store.dataset import SCENE_KINDS

    if "problems/label" in ds.root:
        label = ds["problems/label"]
        return np.array(list(label.attrs["labels"]), object)[label[...]]
    return np.array(SCENE_KINDS, object)[ds.scene_columns()["kind"][ds.problem_scene]]


def problem_flags(ds: Dataset, j: int) -> list[str]:
    """What an import flagged on problem ``j`` (e.g. ``goal collides``); empty for a store without flags."""
    return [IMPORT_FLAGS[n] for n in IMPORT_FLAGS if n in ds.root and bool(ds[n][j])]


def import_flags(ds: Dataset, robot=None) -> tuple[list[str], list[str]]:
    """An imported store's kept-and-flagged problems: ``(errors, warnings)``, a warning per flagged
    problem naming it (index, set, row in the imported file) and its flags, with how far [rad] and at
    which joint an end is outside the limits; an error where an end or the trajectory of a flagged
    problem is further out than an import keeps (:data:`~datagen.interop.LIMIT_SLACK`). Empty for a
    store without flags."""
    from datagen.interop import LIMIT_SLACK
    from datagen.robot.model import default_robot

    present = [n for n in IMPORT_FLAGS if n in ds.root and ds[n].shape == (ds.n_problems,)]
    if not present:
        return [], []
    lim = (robot or default_robot()).limits
    flags = {n: ds[n][...].astype(bool) for n in present}
    sets = set_names(ds)
    rows = ds["problems/source_row"][...] if "problems/source_row" in ds.root else None

    def excess(q: np.ndarray) -> np.ndarray:  # (..., 7) -> (..., 7) [rad] outside the limits (<= 0 inside)
        return np.maximum(lim.lower - q, q - lim.upper)

    n_ik = ds["problems/n_goal_ik"][...]
    ik = ds["problems/goal_ik"][...]
    ik_excess = np.where(np.arange(ik.shape[1])[None, :, None] < n_ik[:, None, None], excess(ik), -np.inf)
    out_by = {"start": excess(ds["problems/start_q"][...]), "goal": ik_excess.max(axis=1)}  # (P, 7)
    errors, warnings = [], []
    for j in np.flatnonzero(np.any([flags[n] for n in present], axis=0)).tolist():
        where = f"problem {j} ({sets[j]}" + (f", import row {rows[j]})" if rows is not None else ")")
        said = []
        for n in present:
            if not flags[n][j]:
                continue
            end = n.split("/")[1].split("_")[0]
            if n.endswith("outside_limits"):
                k = int(np.argmax(out_by[end][j]))
                by = float(out_by[end][j, k])
                said.append(f"{IMPORT_FLAGS[n]} (joint {k + 1} by {by:.3f} rad)")
                if by > LIMIT_SLACK:
                    errors.append(f"{where}: {end} is {by:.3f} rad outside the joint limits at joint {k + 1}, "
                                  f"more than the {LIMIT_SLACK} rad an import keeps")
            else:
                said.append(f"{IMPORT_FLAGS[n]} (ground truth)")
        traj_by = float(excess(ds["problems/trajectory"][j].astype(np.float64)).max())
        if traj_by > LIMIT_SLACK:
            errors.append(f"{where}: its trajectory is {traj_by:.3f} rad outside the joint limits, more than "
                          f"the {LIMIT_SLACK} rad an import keeps")
        warnings.append(f"{where}: {'; '.join(said)}: kept and flagged by the import")
    return errors, warnings


def validate(ds: Dataset, rng: np.random.Generator, sample: int | None = 64,
             tol: float = 0.01) -> tuple[list[str], list[str]]:
    """All checks on ``ds``: ``(errors, warnings)``, lists of one-line messages; valid when there are no
    errors. Warnings name the problems an importer kept and flagged (:func:`import_flags`).

    ``sample``: how many problems (and the views they list) get the ground-truth and render checks;
    ``None`` checks all of them. ``tol`` [m]: the goal-visibility tolerance used to build the data.
    """
    errors = validate_structure(ds)
    if errors or ds.n_problems == 0:
        return errors, []
    errors, warnings = import_flags(ds)
    return errors + _deep_checks(ds, rng, sample, tol), warnings


def _deep_checks(ds: Dataset, rng: np.random.Generator, sample: int | None, tol: float) -> list[str]:
    """Ground truth of the sampled trajectories (expert stores only) and re-renders of their views."""
    from datagen.collision.groundtruth import GroundTruthChecker
    from render.depth import DepthRenderer
    from render.visibility import goal_visible

    errors: list[str] = []
    P = ds.n_problems
    chosen = np.arange(P) if sample is None or sample >= P else np.sort(rng.choice(P, sample, replace=False))
    checkers: dict[int, GroundTruthChecker] = {}
    views_seen: dict[int, list[int]] = {}
    expert = "trajectory_source" not in ds.attrs
    for j in chosen.tolist():
        s = int(ds.problem_scene[j])
        if expert and s not in checkers:
            checkers[s] = GroundTruthChecker(ds.scene(s))
        traj = ds.trajectory(j)
        check = checkers[s].check_trajectory(traj.q, traj.dt, rest_to_rest=True) if expert else None
        if check is not None and not check.ok:
            errors.append(f"problem {j}: trajectory fails ground truth ({check.reason} at waypoint "
                          f"{check.waypoint:.2f})")
        for v in ds.problem_views[j]:
            if v >= 0:
                views_seen.setdefault(int(v), []).append(j)
    res = ds["views/depth"].shape[1]
    renderer = DepthRenderer(resolution=res)
    try:
        for v, problems in sorted(views_seen.items()):
            view = ds.view(v)
            fresh = renderer.render(ds.scene(int(ds.view_scene[v])), view.K, view.T_base_cam)
            both = (view.depth > 0) & (fresh > 0)
            diff = float(np.median(np.abs(view.depth[both] - fresh[both]))) if both.any() else 0.0
            if diff > DEPTH_MEDIAN_TOL or np.mean((view.depth > 0) != (fresh > 0)) > 0.01:
                errors.append(f"view {v}: stored depth differs from a re-render (median {diff * 1e3:.1f} mm)")
            goals = np.stack([ds.root["problems/goal_pose"][j][:3] for j in problems])
            seen = goal_visible(view, goals, tol=tol)
            for j in np.asarray(problems)[~seen]:
                errors.append(f"problem {j}: lists view {v}, which does not show its goal")
    finally:
        renderer.close()
    return errors
