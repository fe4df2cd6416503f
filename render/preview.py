"""A picture of a depth view: colour-mapped depth with a metre colour bar and the goals marked."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from datagen.world.types import View
from render.cameras import project
from render.visibility import goal_visible


def depth_picture(view: View, goal_points: np.ndarray, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG of ``view`` to ``path``: depth (no return in grey), goals ``(N, 3)`` as circles if visible
    and crosses if occluded (goals outside the image are not drawn). Returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    goal_points = np.asarray(goal_points, float)
    if goal_points.ndim != 2 or goal_points.shape[1] != 3:
        raise ValueError(f"expected goal points of shape (N, 3), got {goal_points.shape}")
    path = Path(path)
    H, W = view.depth.shape
    depth = np.ma.masked_equal(view.depth, 0)
    fig = Figure(figsize=(5.4, 4.4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.set_facecolor("0.6")
    im = ax.imshow(depth, cmap="viridis", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="depth [m]")
    uv, z = project(view.K, view.T_base_cam, goal_points)
    seen = goal_visible(view, goal_points)
    in_image = (z > 0) & np.all((uv >= -0.5) & (uv < [W - 0.5, H - 0.5]), axis=1)
    shown = [ax.scatter(*uv[sel].T, s=90, linewidths=2, label=label, **style) for sel, label, style in (
        (in_image & seen, "goal visible", {"facecolors": "none", "edgecolors": "red"}),
        (in_image & ~seen, "goal occluded", {"marker": "x", "c": "red"})) if sel.any()]
    if shown:  # below the image, where it covers no marker
        ax.legend(handles=shown, loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=2, fontsize=8, frameon=False)
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_title(title or f"depth {W}×{H}", fontsize=10)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path)
    return path
