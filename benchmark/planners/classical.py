"""The built-in classical planners: ``linear`` (the floor), ``optimizer`` (cuRobo-N), ``bitstar``
(OMPL BIT*, retimed with toppra) and ``expert`` (optimizer with BIT* fallback, the dataset's solver).

Each plans in its own model of the observation (:mod:`benchmark.observation`) and solves IK for the
goal pose itself, filtered by its planning checker — it never sees the dataset's IK or ground truth.
"""

from __future__ import annotations

import numpy as np

from benchmark.observation import plan_in_world
from benchmark.protocol import Plan, Query, no_solution
from benchmark.registry import forwards
from datagen.world.types import T_WAYPOINTS, Problem


class _Classical:
    """Shared shape: perception (timed as the ``perception`` phase), then :meth:`_solve` on the world
    (:func:`~benchmark.observation.plan_in_world`: once more where occluded space refuses the goal)."""

    def __init__(self, voxel: float | None = None, occlusion: bool = True):
        self.voxel, self.occlusion = voxel, bool(occlusion)  # occlusion=False: occluded space is free (nvblox)

    def plan(self, query: Query) -> Plan:
        return plan_in_world(query, lambda world: self._solve(query, world, np.random.default_rng(query.seed)),
                             self.voxel, self.occlusion)

    def _solve(self, query: Query, world, rng: np.random.Generator) -> tuple[np.ndarray, float, dict[str, float]]:
        """``(waypoints (T, 7), dt, phase_times)``; raises :func:`~benchmark.protocol.no_solution` saying why
        when it finds none."""
        raise NotImplementedError


class _IKFirst(_Classical):
    """Planners that start from the goal's collision-free IK solutions under the planning checker."""

    def __init__(self, ik_starts: int = 32, ik_solutions: int = 8, **kw):
        super().__init__(**kw)
        self.ik_starts, self.ik_solutions = int(ik_starts), int(ik_solutions)

    def _solve(self, query, world, rng):
        from datagen.collision.planning import PlanningChecker
        from datagen.robot.ik import goal_solutions, no_goal_reason

        checker = PlanningChecker(world, query.robot)
        goals = goal_solutions(query.robot, query.goal_pose, checker, rng, self.ik_starts, self.ik_solutions)
        if len(goals) == 0:
            raise no_solution(no_goal_reason(query.robot, query.goal_pose, checker, rng, self.ik_starts))
        return *self._from_goals(query, goals, checker, rng), {}

    def _from_goals(self, query, goals, checker, rng) -> tuple[np.ndarray, float]:
        raise NotImplementedError


class _Linear(_IKFirst):
    def __init__(self, n_waypoints: int = T_WAYPOINTS, **kw):
        super().__init__(**kw)
        self.n_waypoints = int(n_waypoints)

    def _from_goals(self, query, goals, checker, rng):
        from datagen.planning.timing import choose_dt

        goal = goals[np.argmin(np.linalg.norm(goals - query.start_q, axis=1))]
        q = np.linspace(query.start_q, goal, self.n_waypoints)
        return q, float(choose_dt(q, query.robot.limits))


RETIME_WAYPOINTS = (T_WAYPOINTS, 2 * T_WAYPOINTS, 4 * T_WAYPOINTS)


class _BITstar(_IKFirst):
    def __init__(self, time_limit: float = 5.0, **kw):
        super().__init__(**kw)
        self.time_limit = float(time_limit)

    def _from_goals(self, query, goals, checker, rng):
        from datagen.planning.bitstar import plan_bitstar
        from datagen.planning.expert import ExpertConfig, densify, start_invalid
        from datagen.planning.timing import retime, stop_at_vertices

        if why := start_invalid(checker, query.start_q):
            raise no_solution(why)
        path = plan_bitstar(query.start_q, goals, checker, self.time_limit, rng=rng, robot=query.robot)
        if path is None:
            raise no_solution(f"BIT* found no path in {self.time_limit:g} s ({len(goals)} goal IK states)")
        # waypoints resampled along the path cut its corners: take more until the polyline is valid too,
        # and where none is (a path hugging an obstacle), stop at every vertex to stay on the path itself
        for n in RETIME_WAYPOINTS:
            q, dt = retime(path, query.robot.limits, n=n)
            if checker.path_valid(densify(q, ExpertConfig.check_step)):  # the expert's dense check
                return q, dt
        q, dt = stop_at_vertices(path, query.robot.limits, RETIME_WAYPOINTS[-1])
        if checker.path_valid(densify(q, ExpertConfig.check_step)):
            return q, dt
        raise no_solution(f"BIT* path invalid once retimed (at {', '.join(map(str, RETIME_WAYPOINTS))} waypoints, "
                          "and stopping at its vertices)")


class _Expert(_Classical):
    """:func:`datagen.planning.expert.solve` with no acceptance test (a planner never sees ground truth). The
    problem carries no IK: the solver solves IK for the goal pose itself. ``overrides`` are
    ``ExpertConfig`` fields (``time_limit`` is its ``graph_time_limit``); the rest are the dataset's defaults."""

    @forwards("datagen.planning.expert:ExpertConfig")
    def __init__(self, use_graph: bool, voxel: float | None = None, time_limit: float | None = None,
                 occlusion: bool = True, **overrides):
        super().__init__(voxel=voxel, occlusion=occlusion)
        from datagen.planning.expert import ExpertConfig

        if time_limit is not None:
            overrides["graph_time_limit"] = float(time_limit)
        self.use_graph = bool(use_graph)
        self.config = ExpertConfig(**overrides)

    def _solve(self, query, world, rng):
        from datagen.planning.expert import solve

        problem = Problem(scene=-1, start_q=query.start_q, goal_pose=query.goal_pose, goal_q=np.full(7, np.nan),
                          goal_ik=np.zeros((0, 7)), origin="base")
        result = solve(problem, world, rng, config=self.config, use_graph=self.use_graph, robot=query.robot)
        if result.trajectory is None:
            raise no_solution(result.reason.removeprefix("unsolved: "))
        return result.trajectory.q, result.trajectory.dt, result.phase_times  # attempts and graph: difficulty


@forwards(_Linear)
def linear(**args):
    """Straight joint-space line to the nearest collision-free IK goal, timed to the limits (the floor)."""
    return _Linear(**args)


@forwards(_Expert)
def optimizer(attempts: int = 1, **args):
    """Trajectory optimizer from linear seeds only; ``attempts`` retries with fresh seeds (cuRobo-N)."""
    return _Expert(use_graph=False, attempts=int(attempts), **args)


@forwards(_BITstar)
def bitstar(time_limit: float = 5.0, **args):
    """OMPL BIT* to the IK goals (first solution, shortcut), retimed time-optimally with toppra."""
    return _BITstar(time_limit=time_limit, **args)


@forwards(_Expert)
def expert(**args):
    """The dataset's expert (its ExpertConfig defaults): optimizer from linear seeds, BIT* seeds when they fail."""
    return _Expert(use_graph=True, **args)
