"""The kept depth views of a scene — as the pipeline's render stage and ``seeder-data import`` both keep
them: the paper's 12 cameras, more candidates for the goals those miss, then a greedy cover of the goals by
up to ``max_views`` of everything rendered (docs/render.md, "View cover")."""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from datagen.world.scene import Scene
from datagen.world.types import View

RENDER_BUDGET = 48  # renders per scene, the 12 of the grid included
AIM_ROUNDS = 4  # at most this many rounds of aimed cameras (each draws new directions) after the wide round


class SceneViews(NamedTuple):
    """What :func:`render_scene` keeps of one scene with P goals.

    ``views``: the kept views (≤ max_views, in pick order); ``problem_views (P, max_views)`` int32:
    per goal the positions in ``views`` of those showing it (-1 padded); ``unseen (P,)`` bool: no view
    rendered shows the goal (no free line of sight found within the budget), as opposed to a goal seen
    only by views the cover did not keep; ``renders``: views rendered (≤ RENDER_BUDGET).
    """

    views: list[View]
    problem_views: np.ndarray
    unseen: np.ndarray
    renders: int


def render_scene(scene: Scene, goals: np.ndarray, rng: np.random.Generator, *, resolution: int, max_views: int,
                 tol: float, budget: int = RENDER_BUDGET) -> SceneViews:
    """The views of one scene that show goals ``(P, 3)``, ``resolution``² pixels; a goal counts as seen
    within ``tol`` [m] (:func:`render.visibility.goal_visible`).

    Renders the paper's 12 cameras (always); while some goal is unseen and fewer than ``budget`` views
    are rendered, rounds of candidates follow — the grid with JITTER_SCALE × its noise, WIDE_AZIMUTH ×
    WIDE_ELEVATION around the scene, then cameras aimed at the unseen goals (render.cameras). Of a round's
    candidates only those :func:`render.visibility.predicted_visible` says show an unseen goal are
    rendered, most such goals first (ties at random); the aimed rounds end when one has no such candidate.
    :func:`render.visibility.select_views` then keeps up to ``max_views`` of all views rendered. Every
    draw is from ``rng``: the same state gives the same views, and a scene whose goals the grid all shows
    gets exactly the grid's views.
    """
    from render.cameras import JITTER_SCALE, aimed_poses, camera_poses, intrinsics, scene_sphere, wide_poses
    from render.visibility import goal_visible, predicted_visible, problem_views, select_views

    goals = np.asarray(goals, float).reshape(-1, 3)
    renderer = view_renderer(resolution)
    center, radius = scene_sphere(scene)
    K = intrinsics(resolution)
    views: list[View] = []
    visible: list[np.ndarray] = []  # (P,) per view rendered

    def render(T: np.ndarray) -> np.ndarray:
        views.append(View(renderer.render(scene, K, T), K.copy(), T))
        visible.append(goal_visible(views[-1], goals, tol=tol))
        return visible[-1]

    for T in camera_poses(center, radius, rng):
        render(T)
    seen = np.logical_or.reduce(visible, axis=0)

    def aim() -> np.ndarray:
        return aimed_poses(scene, goals[~seen], radius, rng, tol=tol)

    rounds = [lambda: camera_poses(center, radius, rng, noise=JITTER_SCALE), lambda: wide_poses(center, radius, rng)]
    for make in rounds + [aim] * AIM_ROUNDS:
        if seen.all() or len(views) >= budget:
            break
        candidates = make()
        shows = predicted_visible(scene, K, candidates, goals, (resolution, resolution), tol)  # (M, P)
        rendered = 0
        while len(views) < budget:
            gain = np.count_nonzero(shows & ~seen, axis=1)
            if not gain.any():
                break
            best = np.flatnonzero(gain == gain.max())
            pick = int(best[rng.integers(len(best))])
            seen |= render(candidates[pick])
            shows[pick] = False
            rendered += 1
        # an aimed round without a candidate found no line of sight out of the scene to any goal left:
        # more draws would hardly find one
        if make is aim and rendered == 0:
            break
    visible = np.stack(visible)  # (V, P)
    kept = select_views(visible, rng, max_views=max_views)
    return SceneViews([views[k] for k in kept], problem_views(visible, kept, width=max_views), ~seen, len(views))


@functools.lru_cache(maxsize=2)
def view_renderer(resolution: int):
    """The :class:`render.depth.DepthRenderer` of :func:`render_scene` (its ``backend`` is recorded with
    the views), one per process and resolution: starting pybullet and its EGL plugin costs ~1 s."""
    from render.depth import DepthRenderer

    return DepthRenderer(resolution=resolution)
