"""``seeder-data validate``'s deep checks: ground truth and re-rendering, on top of the schema checks.

The structural checks (:func:`datagen.store.dataset.validate_structure`) need no geometry. Here every
sampled trajectory is re-checked by the exact checker (FCL meshes vs primitives, self-collision,
joint/velocity/acceleration/jerk limits), and every sampled view is re-rendered from its stored
camera: the stored depth must match the re-render and each problem listing the view must see its
goal in it. Imported stores (root attribute ``trajectory_source``) carry placeholder trajectories,
not expert solutions — straight lines that may well collide — so only their views are re-checked.
"""

from __future__ import annotations

import numpy as np

from datagen.store.dataset import Dataset, validate_structure

DEPTH_MEDIAN_TOL = 0.002  # m: stored (mm-rounded) depth vs a fresh render of the same camera


def validate(ds: Dataset, rng: np.random.Generator, sample: int | None = 64, tol: float = 0.01) -> list[str]:
    """All checks on ``ds``: a list of one-line messages, empty when valid.

    ``sample``: how many problems (and the views they list) get the ground-truth and render checks;
    ``None`` checks all of them. ``tol`` [m]: the goal-visibility tolerance used to build the data.
    """
    from datagen.collision.groundtruth import GroundTruthChecker
    from render.depth import DepthRenderer
    from render.visibility import goal_visible

    errors = validate_structure(ds)
    if errors or ds.n_problems == 0:
        return errors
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
