"""The view cover: extra cameras until every goal is seen (or the budget is spent), real rendering."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.types import View
from render.cameras import aimed_poses, first_hit, intrinsics, look_at, sample_cameras, scene_sphere
from render.scene_views import RENDER_BUDGET, render_scene
from render.visibility import goal_visible, predicted_visible, problem_views, select_views

RES = 128


def _box(center, inner, wall=0.02, open_face=None) -> list[Cuboid]:
    """The walls of a hollow cube of inner side ``inner`` [m] at ``center``; ``open_face`` e.g. "+x" left out."""
    center = np.asarray(center, float)
    walls = []
    for axis in range(3):
        for sign in (-1, 1):
            if open_face == f"{'+' if sign > 0 else '-'}{'xyz'[axis]}":
                continue
            c = center.copy()
            c[axis] += sign * (inner + wall) / 2
            dims = np.full(3, inner + 2 * wall)
            dims[axis] = wall
            walls.append(Cuboid(c, dims))
    return walls


# A cubby turned away from the robot (its pocket opens at +x) beside a table block: the grid, all on the
# robot's side, sees the table top but not into the pocket.
TABLE = Cuboid(np.array([0.6, 0.5, 0.15]), np.array([0.4, 0.4, 0.3]))
AWAY = Scene.from_primitives("away", [TABLE, *_box([0.7, -0.3, 0.4], 0.3, open_face="+x")])
POCKET_GOAL, TABLE_GOAL = np.array([0.72, -0.3, 0.4]), np.array([0.6, 0.5, 0.35])
# The same cubby closed on all six sides: its goal has no line of sight from anywhere.
CLOSED = Scene.from_primitives("closed", [TABLE, *_box([0.7, -0.3, 0.4], 0.3)])


def _render(scene, goals, seed, **kw):
    return render_scene(scene, np.asarray(goals, float), np.random.default_rng(seed), resolution=RES, max_views=4,
                        tol=0.01, **kw)


def test_first_hit_is_exact_for_boxes_and_cylinders():
    scene = Scene.from_primitives("two", [Cuboid(np.array([1.0, 0.0, 0.0]), np.array([0.2, 0.4, 0.4]))],
                                  [Cylinder(np.array([0.0, 1.0, 0.0]), 0.1, 0.4)])
    o = np.zeros((6, 3))
    d = np.array([[1, 0, 0], [0, 1, 0], [0, 0.5, 0], [-1, 0, 0], [0, 1, 0], [0.3, 1, 0]], float)
    o[4] = [0.0, 1.0, 0.3]  # above the cylinder's cap, ray parallel to it
    o[5] = [0.0, 1.0, 0.0]  # inside the cylinder
    np.testing.assert_allclose(first_hit(scene, o, d), [0.9, 0.9, 1.8, np.inf, np.inf, 0.0])
    up = first_hit(scene, [[0.0, 1.0, -1.0], [1.0, 0.0, 1.0]], [[0, 0, 1], [0, 0, -1]])  # onto cap, box top
    np.testing.assert_allclose(up, [0.8, 0.8])


def test_predicted_visibility_agrees_with_rendered_visibility():
    rng = np.random.default_rng(0)
    lo, hi = AWAY.bounds()
    points = rng.uniform(lo - 0.1, hi + 0.1, (400, 3))
    with_K = [(K, T) for K, T in sample_cameras(AWAY, rng, resolution=RES)]
    from render.scene_views import view_renderer

    r = view_renderer(RES)
    agree = []
    for K, T in with_K:
        rendered = goal_visible(View(r.render(AWAY, K, T), K, T), points)
        predicted = predicted_visible(AWAY, K, T, points, (RES, RES))[0]
        agree.append(np.mean(rendered == predicted))
        assert rendered.any() and (~rendered).any()
    assert np.mean(agree) > 0.98  # they differ only where the goal's pixel grazes a silhouette


def test_a_goal_the_grid_misses_gets_a_view_from_the_extra_rounds():
    goals = [POCKET_GOAL, TABLE_GOAL]
    grid = _render(AWAY, goals, 1, budget=12)  # the paper's grid alone
    assert grid.renders == 12 and list(grid.unseen) == [True, False]
    assert (grid.problem_views[0] < 0).all() and (grid.problem_views[1] >= 0).any()
    sv = _render(AWAY, goals, 1)
    assert 12 < sv.renders <= RENDER_BUDGET and not sv.unseen.any()
    assert (sv.problem_views.max(axis=1) >= 0).all()  # the cover spans the extra rounds' views too
    for j, g in enumerate(goals):
        for k in sv.problem_views[j][sv.problem_views[j] >= 0]:
            assert goal_visible(sv.views[k], g[None])[0]
    seen_by = sv.views[sv.problem_views[0, 0]].T_base_cam[:3, 3]
    assert seen_by[0] > 0.85  # from beyond the pocket's opening at x = 0.85


def test_a_goal_with_no_line_of_sight_is_reported_unseen_within_the_budget():
    center, radius = scene_sphere(CLOSED)
    assert len(aimed_poses(CLOSED, POCKET_GOAL[None], radius, np.random.default_rng(0))) == 0
    sv = _render(CLOSED, [POCKET_GOAL, TABLE_GOAL], 1)
    # no candidate of any round can show it: nothing rendered beyond the grid, rather than the budget spent
    assert sv.renders == 12
    assert list(sv.unseen) == [True, False] and (sv.problem_views[0] < 0).all()
    assert sv.views and (sv.problem_views[1] >= 0).any()
    blind = _render(CLOSED, [POCKET_GOAL], 1)
    assert blind.views == [] and blind.unseen.all() and blind.problem_views.shape == (1, 4)


def test_the_budget_bounds_the_renders():
    sv = _render(AWAY, [POCKET_GOAL, TABLE_GOAL], 1, budget=13)
    assert sv.renders <= 13


def test_same_rng_state_same_views():
    a, b = (_render(AWAY, [POCKET_GOAL, TABLE_GOAL], 5) for _ in range(2))
    assert a.renders == b.renders > 12 and len(a.views) == len(b.views)
    for va, vb in zip(a.views, b.views):
        np.testing.assert_array_equal(va.T_base_cam, vb.T_base_cam)
        np.testing.assert_array_equal(va.depth, vb.depth)
    np.testing.assert_array_equal(a.problem_views, b.problem_views)
    c = _render(AWAY, [POCKET_GOAL, TABLE_GOAL], 6)
    assert not np.array_equal(c.views[0].T_base_cam, a.views[0].T_base_cam)


def test_goals_the_grid_all_shows_get_exactly_the_grids_views():
    goals = np.array([TABLE_GOAL, [0.5, 0.4, 0.4]])
    sv = _render(AWAY, goals, 3)
    rng = np.random.default_rng(3)  # by hand: the paper's 12 cameras, then the greedy pick
    from render.scene_views import view_renderer

    r = view_renderer(RES)
    views = [View(r.render(AWAY, K, T), K, T) for K, T in sample_cameras(AWAY, rng, resolution=RES)]
    visible = np.stack([goal_visible(v, goals) for v in views])
    kept = select_views(visible, rng)
    assert sv.renders == 12
    np.testing.assert_array_equal(np.stack([v.T_base_cam for v in sv.views]), [views[k].T_base_cam for k in kept])
    np.testing.assert_array_equal(sv.problem_views, problem_views(visible, kept))


def test_greedy_cover_keeps_the_view_showing_most_goals_first():
    # three goals in a row in front of a wall; a camera facing it sees all, side cameras one each
    wall = Scene.from_primitives("wall", [Cuboid(np.array([1.0, 0.0, 0.5]), np.array([0.02, 1.0, 1.0]))])
    goals = np.array([[0.8, -0.3, 0.5], [0.8, 0.0, 0.5], [0.8, 0.3, 0.5]])
    K = intrinsics(RES, 60)
    from render.scene_views import view_renderer

    r = view_renderer(RES)
    eyes = [[0.5, -0.3, 0.5], [0.0, 0.0, 0.5], [0.5, 0.3, 0.5]]
    views = [View(r.render(wall, K, T), K, T) for T in look_at(np.array(eyes), goals[[0, 1, 2]])]
    visible = np.stack([goal_visible(v, goals) for v in views])
    assert visible.sum(1).tolist() == [1, 3, 1]
    assert select_views(visible, np.random.default_rng(0), max_views=1).tolist() == [1]


@pytest.mark.parametrize("n_goals", [0])
def test_no_goals_no_views(n_goals):
    sv = _render(AWAY, np.zeros((n_goals, 3)), 0)
    assert sv.views == [] and sv.renders == 12 and sv.problem_views.shape == (0, 4)


def test_problems_without_a_view_are_counted_per_family():
    from dataclasses import replace

    from datagen.store.stats import summarize
    from datagen.world.types import Problem
    from pipelines.interop import ImportSummary

    scenes = [AWAY, CLOSED]
    q = np.zeros(7)
    problems = [Problem(s, q, np.r_[0.5, 0, 0.5, 1, 0, 0, 0], q, q[None], "base") for s in (0, 0, 1, 1, 1)]
    table = summarize(scenes, problems, has_targets=False, no_view=[False, True, True, True, False])
    assert (table["away"]["problems_no_view"], table["closed"]["problems_no_view"], table["all"]["problems_no_view"]) \
        == (1, 2, 3)
    assert summarize(scenes, problems)["all"]["problems_no_view"] is None  # a work folder: not known
    with pytest.raises(ValueError, match="no_view has 2 entries for 5 problems"):
        summarize(scenes, problems, no_view=[True, False])
    summary = ImportSummary(out="x.zarr", problems=5, scenes=2, per_label={"a": 2, "b": 3}, start_collides=0,
                            goal_collides=0, start_outside=0, goal_outside=0, views=3, no_view=3,
                            no_view_per_label={"a": 0, "b": 3}, no_line_of_sight=1, renders=30,
                            trajectory_source="", render_backend="egl")
    line = next(x for x in summary.lines() if x.startswith("views kept"))
    assert line == ("views kept: 3 of 30 rendered (egl); problems with no view showing the goal: 3 (1 seen by no "
                    "view rendered; b 3)")
    seen = replace(summary, no_view=0, no_view_per_label={"a": 0, "b": 0}, no_line_of_sight=0)
    assert "problems with no view showing the goal: 0\n" in "\n".join(seen.lines()) + "\n"
