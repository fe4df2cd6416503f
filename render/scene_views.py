"""The kept depth views of a scene: 12 sampled cameras rendered, up to ``max_views`` of those showing the
goals kept — as the pipeline's render stage and ``seeder-data import`` both keep them."""

from __future__ import annotations

import functools

import numpy as np

from datagen.world.scene import Scene
from datagen.world.types import View


def render_scene(scene: Scene, goals: np.ndarray, rng: np.random.Generator, *, resolution: int, max_views: int,
                 tol: float) -> tuple[list[View], np.ndarray]:
    """The views of one scene that show goals ``(P, 3)``: 12 cameras of ``resolution``² pixels, keep up to
    ``max_views``; a goal counts as seen within ``tol`` [m] (:func:`render.visibility.goal_visible`).

    Returns the kept views and ``(P, max_views)`` int32 positions in them of the views showing
    each goal (-1 padded).
    """
    from render.cameras import sample_cameras
    from render.visibility import goal_visible, problem_views, select_views

    renderer = view_renderer(resolution)
    cams = sample_cameras(scene, rng, resolution=resolution)
    views = [View(renderer.render(scene, K, T), K, T) for K, T in cams]
    visible = np.stack([goal_visible(v, goals, tol=tol) for v in views])  # (12, P)
    kept = select_views(visible, rng, max_views=max_views)
    return [views[k] for k in kept], problem_views(visible, kept, width=max_views)


@functools.lru_cache(maxsize=2)
def view_renderer(resolution: int):
    """The :class:`render.depth.DepthRenderer` of :func:`render_scene` (its ``backend`` is recorded with
    the views), one per process and resolution: starting pybullet and its EGL plugin costs ~1 s."""
    from render.depth import DepthRenderer

    return DepthRenderer(resolution=resolution)
