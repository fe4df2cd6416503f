"""Which views show which goals, and which views of a scene to keep.

A goal position is *visible* in a view if it lies in front of the camera, projects inside the image,
and the depth observed at its pixel is larger than its own depth minus ``tol`` (or there is no return
there: nothing is in front of it). ``tol`` (1 cm) lets a goal that touches a surface count as seen.
:func:`predicted_visible` tells the same from the scene's primitives without rendering (to choose which
candidate cameras are worth a render).
"""

from __future__ import annotations

import numpy as np

from datagen.world.scene import Scene
from datagen.world.types import View
from render.cameras import first_hit, project

MAX_VIEWS = 4


def goal_visible(view: View, points: np.ndarray, tol: float = 0.01) -> np.ndarray:
    """``(N,)`` bool: is each base-frame goal position ``points (N, 3)`` visible in ``view``."""
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"expected goal points of shape (N, 3), got {points.shape}")
    H, W = view.depth.shape
    uv, z = project(view.K, view.T_base_cam, points)
    in_front = z > 0
    pix = np.where(in_front[:, None], np.rint(uv), -1.0)
    inside = in_front & (pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)
    u, v = pix[inside, 0].astype(int), pix[inside, 1].astype(int)
    observed = view.depth[v, u]
    out = np.zeros(len(points), bool)
    out[inside] = (observed == 0) | (observed > z[inside] - tol)
    return out


def predicted_visible(scene: Scene, K: np.ndarray, T_base_cam: np.ndarray, points: np.ndarray,
                      image_shape: tuple[int, int], tol: float = 0.01) -> np.ndarray:
    """``(M, N)`` bool: would camera ``(K (3, 3), T_base_cam[m] (4, 4))`` of an ``image_shape (H, W)``
    image show goal ``points[n] (3,)``, by exact rays against the primitives instead of a render.

    As :func:`goal_visible`: in front, projecting inside the image, and no surface on the line of sight
    nearer to the camera than ``tol`` before the goal (the ray is cast from ``tol`` off the goal towards
    the camera). It can differ from a render only where the goal's pixel ray grazes a silhouette.
    """
    points = np.asarray(points, float).reshape(-1, 3)
    T_base_cam = np.asarray(T_base_cam, float).reshape(-1, 4, 4)
    H, W = image_shape
    rel = points[None] - T_base_cam[:, None, :3, 3]  # (M, N, 3) camera -> goal
    p_cam = np.einsum("mni,mij->mnj", rel, T_base_cam[:, :3, :3])
    z = p_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        pix = np.rint(p_cam[..., :2] / z[..., None] * K[[0, 1], [0, 1]] + K[:2, 2])
    inside = (z > 0) & (pix[..., 0] >= 0) & (pix[..., 0] < W) & (pix[..., 1] >= 0) & (pix[..., 1] < H)
    dist = np.linalg.norm(rel, axis=-1)
    back = -rel / np.maximum(dist, 1e-12)[..., None]  # goal -> camera
    hit = first_hit(scene, (points[None] + tol * back).reshape(-1, 3), back.reshape(-1, 3)).reshape(dist.shape)
    return inside & (hit >= dist - tol)


def select_views(visible: np.ndarray, rng: np.random.Generator, max_views: int = MAX_VIEWS) -> np.ndarray:
    """Indices ``(k,)`` (k ≤ ``max_views``, in pick order) of the views to keep, from ``visible (V, P)`` bool.

    Only views showing at least one goal qualify. Greedy: each pick is a view that shows the most
    problems not yet covered by earlier picks, ties (including "nothing new") broken at random.
    """
    visible = np.asarray(visible, bool)
    if visible.ndim != 2:
        raise ValueError(f"expected visible of shape (V, P) (views × problems), got {visible.shape}")
    candidates = list(np.flatnonzero(visible.any(axis=1)))
    covered = np.zeros(visible.shape[1], bool)
    kept: list[int] = []
    while candidates and len(kept) < max_views:
        gain = np.array([np.count_nonzero(visible[c] & ~covered) for c in candidates])
        best = np.flatnonzero(gain == gain.max())
        pick = candidates.pop(int(best[rng.integers(len(best))]))
        kept.append(int(pick))
        covered |= visible[pick]
    return np.array(kept, dtype=np.int64)


def problem_views(visible: np.ndarray, kept: np.ndarray, width: int = MAX_VIEWS) -> np.ndarray:
    """``(P, width)`` int32: per problem, the positions in ``kept`` of the kept views that show its goal.

    Padded with −1; ``visible (V, P)`` bool as for :func:`select_views`, ``kept (k,)`` its result.
    """
    visible = np.asarray(visible, bool)
    shown = visible[np.asarray(kept, int)].T  # (P, k)
    out = np.full((visible.shape[1], width), -1, np.int32)
    for j, row in enumerate(shown):
        idx = np.flatnonzero(row)[:width]
        out[j, : len(idx)] = idx
    return out
