"""A picture of a problem a person can read: the scene, the robot at start and goal, the goal frame.

Four panels: the arm at the start, the arm at the goal, the trajectory's arm at a few waypoints (all
three in the same perspective, so they compare at a glance), and a top view with both ends' outlines.
Start and goal each get a panel of their own, so neither hides the other. Obstacles are grey, target
regions dashed, the start blue, the goal orange, the goal frame RGB = xyz, the end-effector path black
in every panel, and the trajectory's arms shade from the start's blue to the goal's orange in time.
Drawn with matplotlib's Agg canvas (no display, no pyplot state).
"""

from __future__ import annotations

import numpy as np

from datagen.robot.model import Robot, default_robot
from datagen.robot.transforms import pose_to_matrix, quat_to_matrix
from datagen.world.scene import Scene
from datagen.world.types import Problem

START_COLOUR = "#1f77b4"
GOAL_COLOUR = "#ff7f0e"
PATH_COLOUR = "#111111"
FLAG_COLOUR = "#c00000"
OBSTACLE_COLOUR = "#9a9a9a"
AXIS_LENGTH = 0.1  # m, goal frame axes
ELEVATION, AZIMUTH = 30.0, -125.0  # deg: the perspective panels' camera
CYLINDER_SECTIONS = 24  # sides of a drawn cylinder: fewer than Scene.meshes' default, enough at picture size
N_GHOSTS = 4  # arm poses drawn along a trajectory between its start and its end (both drawn too)


def robot_hulls(robot: Robot, q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each link's collision hull at ``q (7,)``: ``(vertices (V, 3) in the base frame, faces (F, 3))`` —
    the solids the ground truth checks, with few faces to draw."""
    frames = robot.fk(q)
    out = []
    for i, mesh in robot.collision_meshes.items():
        hull = mesh.convex_hull
        out.append((np.asarray(hull.vertices) @ frames[i, :3, :3].T + frames[i, :3, 3], np.asarray(hull.faces)))
    return out


def robot_triangles(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Collision hulls of the robot at ``q (7,)`` as triangles ``(F, 3, 3)`` in the base frame."""
    return np.concatenate([v[f] for v, f in robot_hulls(robot, q)])


def outline(points: np.ndarray) -> np.ndarray:
    """The convex outline ``(K, 2)`` of ``points (N, 2)`` (a link or obstacle seen from above)."""
    from scipy.spatial import ConvexHull

    return points[ConvexHull(points).vertices]


def _region_edges(scene: Scene) -> list[np.ndarray]:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.sum(signs[a] != signs[b]) == 1]
    out = []
    for r in scene.targets:
        corners = (0.5 * signs * r.dims) @ quat_to_matrix(r.quat).T + r.center
        out += [corners[[a, b]] for a, b in edges]
    return out


def _perspective(ax, lo: np.ndarray, hi: np.ndarray) -> None:
    """Axes of a perspective panel: the same camera and metres along every axis, labels inside the panel."""
    ax.view_init(elev=ELEVATION, azim=AZIMUTH)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo, zoom=0.82)  # zoom < 1: room for the tick and axis labels inside the panel
    for axis, name in ((ax.xaxis, "x"), (ax.yaxis, "y"), (ax.zaxis, "z")):
        axis.set_label_text(f"{name} [m]", fontsize=9)
        axis.labelpad = 2
        axis.set_tick_params(labelsize=8, pad=0)
        axis.set_major_locator(_locator())
    ax.zaxis.set_rotate_label(False)  # matplotlib's own angle reads the label upside down here
    ax.zaxis.label.set_rotation(90)


def _locator():
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(nbins=4)  # few ticks: their labels never run into each other


def draw_problem(scene: Scene, problem: Problem, path, robot: Robot | None = None,
                 extra: np.ndarray | None = None, title: str | None = None, flags: tuple[str, ...] = ()) -> str:
    """Write a PNG of ``problem`` in ``scene`` to ``path``; returns the path.

    ``extra (T, 7)``: optional configurations (e.g. the expert trajectory): the end-effector path, and
    a panel of the arm at both ends and :data:`N_GHOSTS` evenly spaced between them. ``title``: the first
    title line (default: the scene's family, index and the problem's origin); ``flags``: what is wrong
    with the problem as given (an import's flags: "goal collides"), a red line under the title.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import LinearSegmentedColormap
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    robot = robot or default_robot()
    if extra is not None:
        extra = np.asarray(extra, float)
        if extra.ndim != 2 or extra.shape[1] != 7:
            raise ValueError(f"extra must be configurations of shape (T, 7), got {extra.shape}")
    obstacles = scene.meshes(CYLINDER_SECTIONS)
    obstacle_tris = obstacles.vertices[obstacles.faces]
    start, goal = robot_hulls(robot, problem.start_q), robot_hulls(robot, problem.goal_q)
    inner = [] if extra is None else np.unique(np.linspace(0, len(extra) - 1, N_GHOSTS + 2).round().astype(int))
    ghosts = [robot_hulls(robot, extra[i]) for i in inner]
    ee = None if extra is None else robot.ee_pose(extra)[:, :3]
    T_goal = pose_to_matrix(problem.goal_pose)
    ramp = LinearSegmentedColormap.from_list("start_to_goal", [START_COLOUR, GOAL_COLOUR])

    def tris(hulls):
        return np.concatenate([v[f] for v, f in hulls])

    everything = np.concatenate([obstacle_tris.reshape(-1, 3), *(v for h in (start, goal, *ghosts) for v, _ in h)])
    lo, hi = everything.min(0) - 0.05, everything.max(0) + 0.05

    fig = Figure(figsize=(13, 11), dpi=110, layout="constrained")  # constrained: titles never overlap
    FigureCanvasAgg(fig)
    panels = [("start", [(start, START_COLOUR, 0.6)]), ("goal", [(goal, GOAL_COLOUR, 0.6)]),
              ("trajectory" if ghosts else "trajectory: none stored",
               [(g, ramp(k / max(len(ghosts) - 1, 1)), 0.3) for k, g in enumerate(ghosts)])]
    for k, (name, arms) in enumerate(panels):
        ax = fig.add_subplot(2, 2, k + 1, projection="3d")
        if len(obstacle_tris):
            ax.add_collection3d(Poly3DCollection(obstacle_tris, facecolor=OBSTACLE_COLOUR, edgecolor="none",
                                                 alpha=0.3))
        for hulls, colour, alpha in arms:
            ax.add_collection3d(Poly3DCollection(tris(hulls), facecolor=colour, edgecolor="none", alpha=alpha))
        edges = _region_edges(scene)
        if edges:  # scenes read back from a dataset carry no target regions
            ax.add_collection3d(Line3DCollection(edges, colors="k", linestyles="dashed",
                                                 linewidths=0.5, alpha=0.5))
        for axis, colour in zip(range(3), ("r", "g", "b")):
            tip = T_goal[:3, 3] + AXIS_LENGTH * T_goal[:3, axis]
            ax.plot(*np.stack([T_goal[:3, 3], tip]).T, color=colour, linewidth=2.5)
        if ee is not None:
            ax.plot(*ee.T, color=PATH_COLOUR, linewidth=1.2)
        _perspective(ax, lo, hi)
        ax.set_title(name, fontsize=11, pad=0)

    ax = fig.add_subplot(2, 2, 4)  # the top view: a plain 2-D plot, so its labels sit where they should
    flat = obstacle_tris[..., :2]
    if len(flat):
        order = np.argsort(obstacle_tris[..., 2].mean(1))  # lower faces first
        ax.add_collection(PolyCollection(flat[order], facecolor="#c8c8c8", edgecolor="none"))
    for hulls, colour, style in ((start, START_COLOUR, "-"), (goal, GOAL_COLOUR, "-")):
        for v, _ in hulls:
            ring = outline(v[:, :2])
            ax.fill(*ring.T, facecolor=colour, alpha=0.25, edgecolor=colour, linewidth=1.0, linestyle=style)
    if ee is not None:
        ax.plot(*ee[:, :2].T, color=PATH_COLOUR, linewidth=1.2)
    for axis, colour in zip(range(2), ("r", "g")):
        tip = T_goal[:2, 3] + AXIS_LENGTH * T_goal[:2, axis]
        ax.plot(*np.stack([T_goal[:2, 3], tip]).T, color=colour, linewidth=2.5)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]", fontsize=9)
    ax.set_ylabel("y [m]", fontsize=9)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3)
    ax.set_title("top view: start and goal outlines", fontsize=11)

    path_note = "; end-effector path black, arms along it blue to orange in time" if extra is not None else ""
    lines = [title or f"{scene.kind} · scene {problem.scene} · {problem.origin} problem",
             f"start blue, goal orange, goal frame RGB = xyz{path_note}"]
    fig.suptitle("\n".join(lines), fontsize=12)
    if flags:
        fig.text(0.5, 0.005, "flagged by the import: " + "; ".join(flags), ha="center", va="bottom",
                 color=FLAG_COLOUR, fontsize=12, fontweight="bold")
    fig.savefig(path)
    return str(path)
