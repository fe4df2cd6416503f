"""From a query's observation to the world a planner plans in.

Depth mode: an ESDF fused from the query's views, the space they occlude counted as occupied
(:mod:`render.occlusion`) except where the robot stands at its start and where the query sends its hand
(:func:`robot_balls`); what no view covers is free, as nvblox treats unobserved space.
Mesh mode: the true primitives (the planning checker takes their analytic SDF). The build is
*perception*, timed apart from planning so the report can show plan time and total time as the
paper does.
"""

from __future__ import annotations

import time

import numpy as np

from benchmark.protocol import Query

APPROACH = (0.0, 0.05, 0.1, 0.15)  # m back from the goal along the hand's z: its way in


def planning_world(query: Query, voxel: float | None = None, occlusion: bool = True):
    """``(world, seconds)``: a ``Scene`` or ``render.esdf.ESDF`` (a WorldSDF) for the query, and its build
    time; ``voxel`` [m] defaults to the ESDF's own; ``occlusion=False``: what the views occlude is free too."""
    t0 = time.perf_counter()
    if query.scene is not None:
        return query.scene, time.perf_counter() - t0
    from render.esdf import ESDF, VOXEL

    if not query.views:
        raise ValueError("depth observation without views: a query needs at least one View")
    world = ESDF.from_views(list(query.views), voxel=VOXEL if voxel is None else voxel,
                            free=robot_balls(query) if occlusion else None, occlusion=occlusion)
    return world, time.perf_counter() - t0


def robot_balls(query: Query) -> tuple:
    """``(centers (M, 3), radii (M,))`` [m]: the space taken as free whatever the views occlude, grown by one
    voxel of the ESDF: the robot's collision spheres at the query's start (it stands there), and its hand's
    at the goal pose and ``APPROACH`` back along the hand's z axis (where the query asks the hand to go)."""
    from datagen.robot.model import default_robot
    from datagen.robot.spheres import load_spheres, sphere_centers
    from datagen.robot.transforms import pose_to_matrix
    from render.esdf import VOXEL

    robot = query.robot or default_robot()
    spheres = load_spheres(robot)
    start = sphere_centers(robot, spheres, query.start_q)
    hand = spheres.link >= robot.ee_index  # the hand and its fingers (frames are in topological order)
    T_hand = robot.ee_matrix(query.start_q)
    local = (start[hand] - T_hand[:3, 3]) @ T_hand[:3, :3]  # the hand's spheres in its own frame
    G = pose_to_matrix(np.asarray(query.goal_pose, float))
    goal = np.concatenate([local @ G[:3, :3].T + G[:3, 3] - d * G[:3, 2] for d in APPROACH])
    centers = np.concatenate([start, goal])
    radii = np.concatenate([spheres.radius, np.tile(spheres.radius[hand], len(APPROACH))])
    return centers, radii + VOXEL


def planning_checker(query: Query, voxel: float | None = None, occlusion: bool = True):
    """``(PlanningChecker, seconds)``: the planner's collision model of the query's world; building the
    checker counts as perception too."""
    from datagen.collision.planning import PlanningChecker

    t0 = time.perf_counter()
    world, _ = planning_world(query, voxel, occlusion)
    return PlanningChecker(world, query.robot), time.perf_counter() - t0
