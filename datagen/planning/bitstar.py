"""The graph fallback: OMPL BIT* in joint space, then shortcutting and an arc-length resample.

BIT* runs in a forked child process: a crash in native code or a stuck callback cannot take the
caller down or outlast ``time_limit`` (the child is killed), and OMPL's process-global random seed
can be set afresh from the caller's generator on every call, which makes the result reproducible.
Validity is the planning checker's, so BIT* never sees the ground truth. The path is only a seed:
the optimizer refines it and the ground truth judges the result.
"""

from __future__ import annotations

import multiprocessing
import pickle
from typing import TYPE_CHECKING

import numpy as np

from datagen.planning.optimizer import seed_profile
from datagen.robot.model import Robot, check_q, default_robot
from datagen.world.types import T_WAYPOINTS

if TYPE_CHECKING:
    from datagen.collision.planning import PlanningChecker

# Extra wall time [s] the child gets beyond the planner's own time limit (fork, setup, the reply).
GRACE_S = 1.0


def plan_bitstar(start_q: np.ndarray, goal_qs: np.ndarray, checker: PlanningChecker, time_limit: float = 5.0, *,
                 rng: np.random.Generator, resolution: float = 0.02, shortcuts: int = 30,
                 n: int = T_WAYPOINTS, robot: Robot | None = None) -> np.ndarray | None:
    """A joint path from ``start_q (7,)`` to any of ``goal_qs (G, 7)`` -> ``(n, 7)`` or None.

    ``checker`` is a ``PlanningChecker``: its ``config_valid`` is the state validity, its
    ``motion_valid`` checks every edge and shortcut at ``resolution`` [rad] steps (collision-free to
    that resolution: a seed, not a certificate). The first solution is kept, shortcut ``shortcuts``
    times (random pairs drawn from ``rng``) and resampled by arc length along
    :func:`datagen.planning.optimizer.seed_profile`.
    None when the start or every goal is invalid, or BIT* finds nothing in ``time_limit`` seconds.
    """
    robot = robot or default_robot()
    start_q = check_q(start_q)
    goal_qs = check_q(goal_qs, batch=True)
    if start_q.shape != (7,):
        raise ValueError(f"expected start_q of shape (7,), got {start_q.shape}")
    if not time_limit > 0:
        raise ValueError(f"time_limit must be positive, got {time_limit}")
    lim = robot.limits
    goal_qs = goal_qs[lim.within(goal_qs) & checker.config_valid(goal_qs)]
    if len(goal_qs) == 0 or not (lim.within(start_q) and checker.config_valid(start_q[None])[0]):
        return None
    seed = int(rng.integers(1, 2**31 - 1))
    path = _run_forked(start_q, goal_qs, checker, lim.lower, lim.upper, time_limit, resolution, seed)
    if path is None:
        return None
    path = shortcut(path, lambda a, b: checker.motion_valid(a, b, resolution=resolution), rng, shortcuts)
    return resample_path(path, seed_profile(n))


def shortcut(path: np.ndarray, motion_valid, rng: np.random.Generator, rounds: int) -> np.ndarray:
    """Shorten ``path (K, 7)``: drop every vertex that a valid straight motion can skip (greedy from the
    start), then try ``rounds`` random shortcuts between points on two different segments.
    ``motion_valid(a (7,), b (7,)) -> bool``. Returns ``(K', 7)`` with the same end points."""
    keep = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = next(j for j in range(len(path) - 1, i, -1) if j == i + 1 or motion_valid(path[i], path[j]))
        keep.append(path[j])
        i = j
    path = np.array(keep)
    for _ in range(rounds):
        if len(path) < 3:
            break
        s = _arc_length(path)
        t0, t1 = np.sort(rng.uniform(0.0, s[-1], 2))
        i0, i1 = np.searchsorted(s, [t0, t1], side="right")  # segment (i-1, i) holds t
        if i1 - i0 < 1:
            continue
        a, b = _point_at(path, s, t0), _point_at(path, s, t1)
        if motion_valid(a, b):
            path = np.concatenate([path[:i0], [a, b], path[i1:]])
    return path


def resample_path(path: np.ndarray, progress: np.ndarray) -> np.ndarray:
    """Points of the polyline ``path (K, 7)`` at arc-length fractions ``progress (n,)`` (non-decreasing,
    0 to 1) -> ``(n, 7)``. Each inner vertex replaces the nearest free sample, so consecutive samples
    never cut a corner: the resampled polyline is the path itself (and as valid) while n allows."""
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 7 or len(path) == 0:
        raise ValueError(f"expected a path of shape (K>=1, 7), got {path.shape}")
    s = _arc_length(path)
    if s[-1] == 0.0:
        return np.repeat(path[:1], len(progress), axis=0)
    u = np.asarray(progress, dtype=np.float64) * s[-1]
    free = np.flatnonzero((u > 0) & (u < s[-1]))
    for v in s[1:-1]:
        if len(free) == 0:
            break
        k = np.argmin(np.abs(u[free] - v))
        u[free[k]] = v
        free = np.delete(free, k)
    u = np.sort(u)
    return np.stack([np.interp(u, s, path[:, j]) for j in range(7)], axis=1)


def _arc_length(path: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def _point_at(path: np.ndarray, s: np.ndarray, t: float) -> np.ndarray:
    return np.array([np.interp(t, s, path[:, j]) for j in range(7)])


def _run_forked(start_q, goal_qs, checker, lower, upper, time_limit, resolution, seed) -> np.ndarray | None:
    """Run :func:`_solve` in a forked child; None if it finds nothing, dies or overruns."""
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, args=(send, start_q, goal_qs, checker, lower, upper, time_limit,
                                             resolution, seed), daemon=True)
    child.start()
    send.close()
    try:
        if recv.poll(time_limit + GRACE_S):
            return pickle.loads(recv.recv_bytes())
        return None
    except EOFError:  # the child died (e.g. a native crash) before replying
        return None
    finally:
        recv.close()
        if child.is_alive():
            child.kill()
        child.join()


def _child(send, *args):
    try:
        send.send_bytes(pickle.dumps(_solve(*args)))
    finally:
        send.close()


def _solve(start_q, goal_qs, checker, lower, upper, time_limit, resolution, seed) -> np.ndarray | None:
    """BIT* with "stop on the first solution" -> the raw path ``(K, 7)`` or None (runs in the child)."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)
    ou.RNG.setSeed(seed)  # fresh process: the global seed takes effect
    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    for i in range(7):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    def vec(s) -> np.ndarray:
        return np.array([s[i] for i in range(7)])

    class EdgeValidator(ob.MotionValidator):
        """A whole edge in one batched call (a per-state Python callback costs ~0.1 ms a state)."""

        def checkMotion(self, s1, s2):
            return checker.motion_valid(vec(s1), vec(s2), resolution=resolution)

    si.setStateValidityChecker(lambda s: bool(checker.config_valid(vec(s)[None])[0]))
    si.setMotionValidator(EdgeValidator(si))
    si.setup()

    def state(q):
        s = space.allocState()
        for i in range(7):
            s[i] = float(q[i])
        return s

    pdef = ob.ProblemDefinition(si)
    pdef.addStartState(state(start_q))
    goal = ob.GoalStates(si)
    for q in goal_qs:
        goal.addState(state(q))
    pdef.setGoal(goal)
    pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = og.BITstar(si)
    planner.setStopOnSolnImprovement(True)
    planner.setProblemDefinition(pdef)
    planner.setup()
    planner.solve(ob.timedPlannerTerminationCondition(float(time_limit)))
    if not pdef.hasExactSolution():
        return None
    p = pdef.getSolutionPath()
    return np.array([[p.getState(k)[i] for i in range(7)] for k in range(p.getStateCount())])
