"""From a query's observation to the world a planner plans in.

Depth mode: an ESDF fused from the query's views, the space they occlude counted as occupied
(:mod:`render.occlusion`) except where the robot stands at its start and where the query sends its hand
(:func:`robot_balls`); what no view covers is free, as nvblox treats unobserved space. Occluded space is a
prior: where it refuses every way the arm can hold the goal pose, :func:`plan_in_world` takes the arm as
free at the goal configurations that clear the seen surface (the query asks for that pose, so one of
them is how the arm gets there) and plans once more.
Mesh mode: the true primitives (the planning checker takes their analytic SDF). The build is
*perception*, timed apart from planning so the report can show plan time and total time as the
paper does.
"""

from __future__ import annotations

import time

import numpy as np

from benchmark.protocol import Plan, PlanError, Query

APPROACH = (0.0, 0.05, 0.1, 0.15)  # m back from the goal along the hand's z: its way in


def planning_world(query: Query, voxel: float | None = None, occlusion: bool = True,
                   goal_q: np.ndarray | None = None):
    """``(world, seconds)``: a ``Scene`` or ``render.esdf.ESDF`` (a WorldSDF) for the query, and its build
    time; ``voxel`` [m] defaults to the ESDF's own; ``occlusion=False``: what the views occlude is free too;
    ``goal_q (G, 7)`` [rad]: the arm at these configurations is free of it too (:func:`robot_balls`)."""
    t0 = time.perf_counter()
    if query.scene is not None:
        return query.scene, time.perf_counter() - t0
    from render.esdf import ESDF, VOXEL

    if not query.views:
        raise ValueError("depth observation without views: a query needs at least one View")
    world = ESDF.from_views(list(query.views), voxel=VOXEL if voxel is None else voxel,
                            free=robot_balls(query, goal_q) if occlusion else None, occlusion=occlusion)
    return world, time.perf_counter() - t0


def robot_balls(query: Query, goal_q: np.ndarray | None = None) -> tuple:
    """``(centers (M, 3), radii (M,))`` [m]: the space taken as free whatever the views occlude, grown by one
    voxel of the ESDF: the robot's collision spheres at the query's start (it stands there) and at the
    configurations ``goal_q (G, 7)`` [rad] if given, and its hand's at the goal pose and ``APPROACH`` back
    along the hand's z axis (where the query asks the hand to go)."""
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
    arm = sphere_centers(robot, spheres, np.reshape(np.zeros((0, 7)) if goal_q is None else goal_q, (-1, 7)))
    centers = np.concatenate([start, goal, arm.reshape(-1, 3)])
    radii = np.concatenate([spheres.radius, np.tile(spheres.radius[hand], len(APPROACH)),
                            np.tile(spheres.radius, len(arm))])
    return centers, radii + VOXEL


def plan_in_world(query: Query, solve, voxel: float | None = None, occlusion: bool = True) -> Plan:
    """The :class:`~benchmark.protocol.Plan` of ``solve`` (world -> ``(waypoints, dt, phase_times)``, raising
    :class:`~benchmark.protocol.PlanError` when it finds nothing) in the query's planning world, its build
    timed as the ``perception`` phase. Where it refuses every goal IK solution (``GOAL_REFUSED``) and the
    world holds occluded space, the goal's IK solutions that clear the seen surface (occluded space aside)
    are taken as free too, the world is rebuilt so, and ``solve`` runs once more in it; the rebuild counts
    as perception, that IK as planning."""
    world, seconds = planning_world(query, voxel, occlusion)
    try:
        q, dt, phases = solve(world)
        return Plan(q, dt, {"perception": seconds, **phases})
    except PlanError as e:
        from dataclasses import replace

        from datagen.collision.planning import PlanningChecker
        from datagen.robot.ik import GOAL_REFUSED, goal_solutions

        if e.reason != "no_solution" or not str(e).startswith(GOAL_REFUSED) or getattr(world, "occluded", None) is None:
            raise
        seen_only = PlanningChecker(replace(world, occluded=None), query.robot)
        goal_q = goal_solutions(query.robot, query.goal_pose, seen_only, np.random.default_rng([query.seed, 1]))
        if len(goal_q) == 0:
            raise
    world, more = planning_world(query, voxel, occlusion, goal_q)
    q, dt, phases = solve(world)
    return Plan(q, dt, {"perception": seconds + more, **phases})
