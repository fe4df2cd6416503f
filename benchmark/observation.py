"""From a query's observation to the world a planner plans in.

Depth mode: an ESDF fused from the query's views (unobserved space is free, as nvblox treats it).
Mesh mode: the true primitives (the planning checker takes their analytic SDF). The build is
*perception*, timed apart from planning so the report can show plan time and total time as the
paper does.
"""

from __future__ import annotations

import time

from benchmark.protocol import Query


def planning_world(query: Query, voxel: float | None = None):
    """``(world, seconds)``: a ``Scene`` or ``render.esdf.ESDF`` (a WorldSDF) for the query, and its build
    time; ``voxel`` [m] defaults to the ESDF's own."""
    t0 = time.perf_counter()
    if query.scene is not None:
        return query.scene, time.perf_counter() - t0
    from render.esdf import ESDF, VOXEL

    if not query.views:
        raise ValueError("depth observation without views: a query needs at least one View")
    world = ESDF.from_views(list(query.views), voxel=VOXEL if voxel is None else voxel)
    return world, time.perf_counter() - t0


def planning_checker(query: Query, voxel: float | None = None):
    """``(PlanningChecker, seconds)``: the planner's collision model of the query's world; building the
    checker counts as perception too."""
    from datagen.collision.planning import PlanningChecker

    t0 = time.perf_counter()
    world, _ = planning_world(query, voxel)
    return PlanningChecker(world, query.robot), time.perf_counter() - t0
