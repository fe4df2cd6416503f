"""A picture of a problem a person can read: the scene, the robot at start and goal, the goal frame.

Two panels of the same 3-D content — a perspective view and an orthographic top view — drawn with
matplotlib's Agg canvas (no display, no pyplot state). Obstacles are grey, target regions dashed,
the robot's collision hulls blue at the start and orange at the goal, the goal frame RGB = xyz, and
optionally a trajectory in green: its end-effector path and ghosts of the arm at a few of its waypoints.
"""

from __future__ import annotations

import numpy as np

from datagen.robot.model import Robot, default_robot
from datagen.robot.transforms import pose_to_matrix, quat_to_matrix
from datagen.world.scene import Scene
from datagen.world.types import Problem

START_COLOUR = "#1f77b4"
GOAL_COLOUR = "#ff7f0e"
EXTRA_COLOUR = "#2ca02c"
OBSTACLE_COLOUR = "#9a9a9a"
AXIS_LENGTH = 0.1  # m, goal frame axes
VIEWS = (("perspective", 30.0, -125.0, "persp"), ("top", 90.0, -90.0, "ortho"))
CYLINDER_SECTIONS = 24  # sides of a drawn cylinder: fewer than Scene.meshes' default, enough at picture size
N_GHOSTS = 3  # arm poses drawn along a trajectory, between its start and its end


def robot_triangles(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Collision hulls of the robot at ``q (7,)`` as triangles ``(F, 3, 3)`` in the base frame (the
    solids the ground truth checks, with few faces to draw)."""
    frames = robot.fk(q)
    tris = []
    for i, mesh in robot.collision_meshes.items():
        hull = mesh.convex_hull
        v = np.asarray(hull.vertices) @ frames[i, :3, :3].T + frames[i, :3, 3]
        tris.append(v[hull.faces])
    return np.concatenate(tris)


def _region_edges(scene: Scene) -> list[np.ndarray]:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.sum(signs[a] != signs[b]) == 1]
    out = []
    for r in scene.targets:
        corners = (0.5 * signs * r.dims) @ quat_to_matrix(r.quat).T + r.center
        out += [corners[[a, b]] for a, b in edges]
    return out


def draw_problem(scene: Scene, problem: Problem, path, robot: Robot | None = None,
                 extra: np.ndarray | None = None) -> str:
    """Write a PNG of ``problem`` in ``scene`` to ``path``; returns the path.

    ``extra (T, 7)``: optional configurations (e.g. the expert trajectory) drawn as a green end-effector
    path with faint ghosts of the arm at :data:`N_GHOSTS` of them, evenly spaced between the ends.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    robot = robot or default_robot()
    if extra is not None:
        extra = np.asarray(extra, float)
        if extra.ndim != 2 or extra.shape[1] != 7:
            raise ValueError(f"extra must be configurations of shape (T, 7), got {extra.shape}")
    obstacles = scene.meshes(CYLINDER_SECTIONS)
    obstacle_tris = obstacles.vertices[obstacles.faces]
    start_tris, goal_tris = robot_triangles(robot, problem.start_q), robot_triangles(robot, problem.goal_q)
    inner = [] if extra is None else np.unique(np.linspace(0, len(extra) - 1, N_GHOSTS + 2).round().astype(int))[1:-1]
    ghosts = [robot_triangles(robot, extra[i]) for i in inner]
    T_goal = pose_to_matrix(problem.goal_pose)

    everything = np.concatenate([t.reshape(-1, 3) for t in (obstacle_tris, start_tris, goal_tris, *ghosts)])
    lo, hi = everything.min(0) - 0.05, everything.max(0) + 0.05

    fig = Figure(figsize=(13, 6.5), dpi=110, layout="constrained")  # constrained: titles never overlap
    FigureCanvasAgg(fig)
    for k, (name, elev, azim, proj) in enumerate(VIEWS):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.set_proj_type(proj)
        ax.view_init(elev=elev, azim=azim)
        if len(obstacle_tris):
            ax.add_collection3d(Poly3DCollection(obstacle_tris, facecolor=OBSTACLE_COLOUR, edgecolor="none",
                                                 alpha=0.35))
        for tris in ghosts:
            ax.add_collection3d(Poly3DCollection(tris, facecolor=EXTRA_COLOUR, edgecolor="none", alpha=0.12))
        for tris, colour in ((start_tris, START_COLOUR), (goal_tris, GOAL_COLOUR)):
            ax.add_collection3d(Poly3DCollection(tris, facecolor=colour, edgecolor="none", alpha=0.55))
        edges = _region_edges(scene)
        if edges:  # scenes read back from a dataset carry no target regions
            ax.add_collection3d(Line3DCollection(edges, colors="k", linestyles="dashed",
                                                 linewidths=0.5, alpha=0.5))
        for axis, colour in zip(range(3), ("r", "g", "b")):
            tip = T_goal[:3, 3] + AXIS_LENGTH * T_goal[:3, axis]
            ax.plot(*np.stack([T_goal[:3, 3], tip]).T, color=colour, linewidth=2.5)
        if extra is not None:
            ee = robot.ee_pose(extra)[:, :3]
            ax.plot(*ee.T, color=EXTRA_COLOUR, linewidth=1.5)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(hi - lo)  # metres the same length along every axis
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        if proj == "ortho":
            ax.set_zticks([])
        else:
            ax.zaxis.set_rotate_label(False)  # matplotlib's own angle reads the label upside down here
            ax.set_zlabel("z [m]", rotation=90)
        ax.set_title(name, pad=0)
    path_note = ", trajectory green" if extra is not None else ""
    fig.suptitle(f"{scene.kind} · scene {problem.scene} · {problem.origin} problem\n"
                 f"start blue, goal orange{path_note}, goal frame RGB = xyz", fontsize=11)
    fig.savefig(path)
    return str(path)
