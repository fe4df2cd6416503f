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
import time
from typing import TYPE_CHECKING

import numpy as np

from datagen.planning.optimizer import seed_profile
from datagen.robot.model import Robot, check_q, default_robot
from datagen.world.types import T_WAYPOINTS

if TYPE_CHECKING:
    from datagen.collision.planning import PlanningChecker

# Extra wall time [s] the child gets beyond the planner's own time limit (fork, setup, the reply).
GRACE_S = 1.0
REWIRE_FACTOR = 2.0  # BIT*'s rewiring factor (OMPL's default 1.1): more neighbours per vertex, a first solution sooner
APPROACH = 0.1  # m: pre-goals this far back along each goal's hand z are goal states too (the way into a pocket)
APPROACH_STEPS = 2  # pre-goals at 1, 2 x APPROACH: the farthest whose straight way in is valid is the goal state


def plan_bitstar(start_q: np.ndarray, goal_qs: np.ndarray, checker: PlanningChecker, time_limit: float = 5.0, *,
                 rng: np.random.Generator, resolution: float = 0.02, shortcuts: int = 30,
                 n: int = T_WAYPOINTS, robot: Robot | None = None, lazy: bool = True,
                 approach: float = APPROACH) -> np.ndarray | None:
    """A joint path from ``start_q (7,)`` to any of ``goal_qs (G, 7)`` -> ``(n, 7)`` or None.

    ``checker`` is a ``PlanningChecker``: its ``config_valid`` is the state validity, its
    ``motion_valid`` certifies every edge and shortcut of the result at ``resolution`` [rad] steps
    (collision-free to that resolution: a seed, not a certificate). With ``lazy`` the search and the
    shortcuts check only the states of a motion (``motion_states_valid``) and the result's motions are
    certified after, the full check taking over where one fails (see :func:`_solve`); ``lazy=False``
    certifies every motion looked at (slower, the same validity). Pre-goals ``approach`` [m] back along
    each goal's hand z axis (:func:`pregoals`; 0: none) whose straight motion in to their goal is valid
    are goal states as well, the motion in appended: a goal deep in a shelf or a box is reached through
    a narrow pocket that uniform samples rarely hit, its pre-goal from open space. The first solution is
    kept, shortcut ``shortcuts`` times (random pairs drawn from ``rng``) and resampled by arc length along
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
    pre = (np.stack([pregoals(robot, goal_qs, k * approach) for k in range(1, APPROACH_STEPS + 1)])
           if approach > 0 else None)
    path = _run_forked(start_q, goal_qs, checker, lim.lower, lim.upper, time_limit, resolution, seed, lazy, pre)
    if path is None:
        return None
    def motion_valid(a, b):
        return checker.motion_valid(a, b, resolution=resolution)

    if lazy:  # shortcuts whose states are valid, kept if the result is certified, else the full check's
        short = shortcut(path, lambda a, b: checker.motion_states_valid(a, b, resolution=resolution), rng, shortcuts)
        if all(motion_valid(a, b) for a, b in zip(short[:-1], short[1:])):
            return resample_path(short, seed_profile(n))
    return resample_path(shortcut(path, motion_valid, rng, shortcuts), seed_profile(n))


def pregoals(robot: Robot, goals: np.ndarray, distance: float) -> np.ndarray:
    """Configurations ``(G, 7)`` near ``goals (G, 7)`` with the hand ``distance`` [m] back along each goal's hand
    z axis, same orientation: a few damped least-squares steps from the goal (as the expert's approach
    seeds), clipped to the joint limits."""
    T_goal = robot.ee_matrix(goals)
    target = T_goal[:, :3, 3] - distance * T_goal[:, :3, 2]
    q = np.array(goals, dtype=np.float64)
    for _ in range(4):
        T = robot.ee_matrix(q)
        R_err = T_goal[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2)
        w = 0.5 * np.stack([R_err[:, 2, 1] - R_err[:, 1, 2], R_err[:, 0, 2] - R_err[:, 2, 0],
                            R_err[:, 1, 0] - R_err[:, 0, 1]], -1)  # small-angle orientation error
        err = np.concatenate([target - T[:, :3, 3], w], axis=1)
        J = robot.ee_jacobian(q)
        step = np.linalg.solve(J @ np.swapaxes(J, 1, 2) + 1e-4 * np.eye(6), err[..., None])[..., 0]
        q = np.clip(q + np.einsum("gji,gj->gi", J, step), robot.limits.lower, robot.limits.upper)
    return q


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


def _run_forked(start_q, goal_qs, checker, lower, upper, time_limit, resolution, seed,
                lazy: bool = True, pregoal_qs: np.ndarray | None = None) -> np.ndarray | None:
    """Run :func:`_solve` in a forked child; None if it finds nothing, dies or overruns."""
    # imported here, once per process, so that each child inherits OMPL instead of loading it (~50 ms);
    # importing creates no generator, so the child's setSeed still takes effect
    from ompl import base, geometric, util  # noqa: F401

    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, args=(send, start_q, goal_qs, checker, lower, upper, time_limit,
                                             resolution, seed, lazy, pregoal_qs), daemon=True)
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


def _solve(start_q, goal_qs, checker, lower, upper, time_limit, resolution, seed,
           lazy: bool = True, pregoal_qs: np.ndarray | None = None) -> np.ndarray | None:
    """BIT* with "stop on the first solution" -> the raw path ``(K, 7)`` or None (runs in the child).

    The search is lazy: an edge is valid when its states are (:meth:`PlanningChecker.motion_states_valid`,
    one batched call), and only the first solution's edges get the full :meth:`PlanningChecker.motion_valid`
    (the motion between near-contact states certified), which costs ~10x more per edge and is wasted on
    the many edges that never reach the path. When one of them fails, the search runs again with the full
    check on every edge for what is left of ``time_limit``. ``lazy=False``: that full search alone.
    ``pregoal_qs (L, G, 7)``: per goal, pre-goals ever farther back (layer l is l + 1 steps back); the
    farthest whose chain of motions in to the goal passes the search's edge check is a goal state too,
    and a path that ends there gets the chain appended (an approach in several nearly collinear steps,
    so that a retiming spline does not cut the corner into the pocket)."""
    from ompl import util as ou

    deadline = time.monotonic() + time_limit
    ou.setLogLevel(ou.LOG_WARN)
    ou.RNG.setSeed(seed)  # fresh process: the global seed takes effect (each search draws on in turn)

    def state_valid(q):
        return bool(checker.config_valid(q[None])[0])

    def motion_valid(a, b):
        return checker.motion_valid(a, b, resolution=resolution)

    pre = np.zeros((0, len(goal_qs), 7)) if pregoal_qs is None else np.asarray(pregoal_qs, dtype=np.float64)

    def search(edge_valid):
        ins = []  # (goal state, the states after it on the way in)
        for k, goal in enumerate(goal_qs):
            way = [goal]
            for q in pre[:, k]:
                if not edge_valid(q, way[0]):
                    break
                way.insert(0, q)
            if len(way) > 1:
                ins.append((way[0], way[1:]))
        ends = np.concatenate([goal_qs, np.reshape([e for e, _ in ins], (-1, 7))])
        left = deadline - time.monotonic()
        path = _search(start_q, ends, lower, upper, left, edge_valid, state_valid) if left > 0 else None
        if path is not None and ins:
            k = int(np.argmin(np.abs(ends - path[-1]).max(axis=1)))
            if k >= len(goal_qs):  # it ends at a pre-goal: go in to its goal
                path = np.concatenate([path, ins[k - len(goal_qs)][1]])
        return path

    if not lazy:
        return search(motion_valid)
    path = search(lambda a, b: checker.motion_states_valid(a, b, resolution=resolution))
    if path is None or all(motion_valid(a, b) for a, b in zip(path[:-1], path[1:])):
        return path
    return search(motion_valid)


def _search(start_q, goal_qs, lower, upper, time_limit, edge_valid, state_valid) -> np.ndarray | None:
    """One BIT* run in the joint box ``[lower, upper]`` with ``edge_valid(a (7,), b (7,)) -> bool`` as the
    motion check and ``state_valid(q (7,)) -> bool`` as the state check -> the first solution ``(K, 7)``
    or None within ``time_limit`` seconds."""
    from ompl import base as ob
    from ompl import geometric as og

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
            return edge_valid(vec(s1), vec(s2))

    si.setStateValidityChecker(lambda s: state_valid(vec(s)))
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
    planner.setRewireFactor(REWIRE_FACTOR)
    planner.setProblemDefinition(pdef)
    planner.setup()
    planner.solve(ob.timedPlannerTerminationCondition(float(time_limit)))
    if not pdef.hasExactSolution():
        return None
    p = pdef.getSolutionPath()
    return np.array([[p.getState(k)[i] for i in range(7)] for k in range(p.getStateCount())])
