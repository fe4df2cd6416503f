"""The expert solver of the dataset: the optimizer from straight-line seeds (to the goal's IK
solutions, directly and through a pre-goal behind the hand), and when those fail, BIT* paths as
seeds (the trajectory is then labelled ``graph_planner``).

A trajectory is returned only if it is finite, within joint limits, reaches the goal within 5 mm and
2.86°, meets the velocity/acceleration/jerk limits at its dt, is collision-free under the planning
checker densely along its path, and passes ``accept`` (data generation passes the ground-truth
check; the benchmark passes none, since a planner never sees ground truth). Among the seeds that pass,
the one with the lowest score is kept:

    score = duration [s] + max|jerk| / 1000 [rad/s³] + (δt / 5 mm + δr / 2.86°) / 10

so speed and smoothness decide, and pose error breaks ties between otherwise equal seeds.
:func:`refine` is that optimize-then-select step alone, for a planner that brings its own seeds.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

# at module level, not per call: the solver's fork server preloads this module, so its children
# inherit the checker's modules instead of importing them per batch (~0.3 s each)
from datagen.collision.planning import PlanningChecker
from datagen.planning.bitstar import plan_bitstar, pregoals, resample_path
from datagen.planning.optimizer import OptimizerConfig, OptimizeResult, jitter, linear_seeds, optimize, seed_profile
from datagen.planning.timing import DT_BOUNDS, plateau_resample, required_dt
from datagen.robot.derivatives import finite_differences
from datagen.robot.model import Robot, default_robot
from datagen.robot.transforms import pose_error
from datagen.world.types import Problem, Trajectory


@dataclass(frozen=True)
class ExpertConfig:
    """``n_seeds`` trajectories per optimizer call: straight lines to up to ``n_goals`` IK solutions
    (fresh IK when the problem carries fewer), as many through a pre-goal ``approach`` m back along
    the hand's axis, the rest jittered copies (``jitter`` rad).
    ``attempts`` optimizer calls with fresh seeds before the graph fallback (0: BIT* seeds only);
    BIT* gets ``graph_time_limit`` s and its path ``graph_jitter``-rad copies. Tolerances in m and
    degrees; ``check_step`` [rad] is the joint step of the dense planning-collision check; every
    ``check_every`` optimizer iterations the seeds are checked, stopping at the first acceptable one."""

    n_seeds: int = 12
    n_goals: int = 4
    jitter: float = 0.3
    attempts: int = 2
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    graph_time_limit: float = 5.0
    graph_jitter: float = 0.1
    position_tol: float = 0.005
    rotation_tol_deg: float = 2.86
    check_step: float = 0.01
    check_every: int = 5  # optimizer iterations between looks for an acceptable seed
    approach: float = 0.1  # m: also seed through a pre-goal this far back along the hand's z (0: off)
    # the accepted trajectory is optimized again (:func:`faster`) at these fractions of its dt, for
    # this many iterations, velocity and acceleration allowed up to this fraction of the limits;
    # () keeps the first solution's timing
    retime_scales: tuple[float, ...] = (0.45, 0.6)
    retime_iterations: int = 12
    retime_fraction: float = 0.95
    retime_jerk: float = 150.0  # rad/s³, cap of the re-optimization (the robot's limits are 3750+)
    retime_ramp: float = 0.25  # start it from the path resampled at plateau_profile(ramp) times (0: as found)
    retime_pin: int = 1  # waypoints held at each end; the first solution's 3 (PIN) spend 4 of 31 steps at rest


@dataclass(frozen=True)
class SolveResult:
    """``trajectory`` (None if unsolved), whether BIT* seeded it, wall ``solve_time`` [s], optimizer
    ``iterations`` summed over calls, ``reason`` ('' when solved, else "unsolved: ...") and
    ``phase_times``, seconds per stage that ran, in order: ``goal IK``, ``attempt 1``, ``attempt 2``, …
    (the straight-line seeds' optimizations), ``graph`` (BIT* and the optimization of its seeds) — so a
    benchmark can tell the problems the expert solved at its first attempt from those that needed more."""

    trajectory: Trajectory | None
    graph_planner: bool
    solve_time: float
    iterations: int
    reason: str
    phase_times: dict[str, float] = field(default_factory=dict)


Accept = Callable[[Trajectory], tuple[bool, str]]


def solve(problem: Problem, world, rng: np.random.Generator, config: ExpertConfig = ExpertConfig(),
          accept: Accept | None = None, use_graph: bool = True, robot: Robot | None = None) -> SolveResult:
    """Solve ``problem`` in ``world`` (a :class:`~datagen.world.scene.Scene` or any WorldSDF).

    ``accept(trajectory) -> (ok, reason)`` is the final judge (e.g. the ground-truth check). Never
    raises for an infeasible problem: it ends as ``reason = "unsolved: ..."``.
    """
    t0 = time.perf_counter()
    start, goal_pose = _check_problem(problem)
    robot = robot or default_robot()
    checker = PlanningChecker(world, robot=robot)
    iterations, phases, t_stage = 0, {}, t0

    def stage(name: str) -> None:  # the stage that ran since the last one ended
        nonlocal t_stage
        now = time.perf_counter()
        phases[name], t_stage = now - t_stage, now

    def done(traj: Trajectory | None, reason: str) -> SolveResult:
        return SolveResult(traj, bool(traj is not None and traj.graph_planner), time.perf_counter() - t0,
                           iterations, reason, phases)

    if why := start_invalid(checker, start):
        return done(None, f"unsolved: {why}")
    if np.linalg.norm(goal_pose[:3] - _shoulder(robot)) > _reach(robot):
        return done(None, "unsolved: goal out of reach")
    goals = np.asarray(problem.goal_ik, dtype=np.float64).reshape(-1, 7)
    goals = goals[np.all(np.isfinite(goals), 1) & robot.limits.within(goals)]
    goals = goals[checker.config_valid(goals)] if len(goals) else goals
    if len(goals) < config.n_goals:
        goals = _more_goals(robot, goal_pose, goals, checker, rng, config.n_goals)
    if len(goals) == 0:
        from datagen.robot.ik import no_goal_reason

        return done(None, f"unsolved: {no_goal_reason(robot, goal_pose, checker, rng)}")
    stage("goal IK")
    why = "no straight-line attempts"
    for attempt in range(config.attempts):
        if attempt > 0:
            goals = _more_goals(robot, goal_pose, goals, checker, rng, config.n_goals)
        # later attempts start from the goals not used yet (fresh IK lands at the end)
        ends = np.roll(goals, -attempt * config.n_goals, axis=0)[: config.n_goals]
        seeds = linear_seeds(start, ends)
        if config.approach > 0:
            seeds = np.concatenate([seeds, approach_seeds(robot, start, ends, config.approach)])
        seeds = np.concatenate([seeds, jitter(seeds, max(0, config.n_seeds - len(seeds)), rng, config.jitter)])
        traj, why, n = _optimize_and_pick(seeds, start, goal_pose, checker, robot, config, accept, graph=False)
        iterations += n
        stage(f"attempt {attempt + 1}")
        if traj is not None:
            return done(traj, "")
    if not use_graph:
        return done(None, f"unsolved: {why}")
    path = plan_bitstar(start, goals, checker, config.graph_time_limit, rng=rng, robot=robot)
    if path is None:
        stage("graph")
        return done(None, f"unsolved: {why}; BIT* found no path in {config.graph_time_limit:g} s")
    seeds = np.concatenate([path[None], jitter(path[None], max(0, config.n_seeds - 1), rng, config.graph_jitter)])
    traj, gwhy, n = _optimize_and_pick(seeds, start, goal_pose, checker, robot, config, accept, graph=True)
    iterations += n
    stage("graph")
    return done(traj, "" if traj is not None else f"unsolved: {why}; from BIT* seeds: {gwhy}")


def start_invalid(checker: PlanningChecker, start_q: np.ndarray) -> str:
    """Why no plan can start at ``start_q (7,)`` [rad] under ``checker``: ``"start <reason>"`` (a joint
    outside its limits, a collision: :meth:`PlanningChecker.explain`), or '' when it is valid. The expert
    and the benchmark's planners that check the start report it in these words."""
    why = checker.explain(start_q)
    return f"start {why}" if why else ""


def refine(seeds: np.ndarray, start_q: np.ndarray, goal_pose: np.ndarray, checker: PlanningChecker, robot: Robot,
           config: ExpertConfig, *, early_stop: bool) -> tuple[Trajectory | None, str]:
    """Refine given seeds as the expert refines its own: optimize, then keep the best that passes the
    expert's checks (pose tolerance, limits, dense planning-collision check, then :func:`score`).

    ``seeds (n, T, 7)`` [rad], ``start_q (7,)`` [rad], ``goal_pose (7,)`` xyz [m] + wxyz of ``panda_hand``
    in the base frame, ``checker`` the planning model of the world. ``early_stop``: look for an acceptable
    seed every ``config.check_every`` iterations and stop at the first (``config.optimizer.iterations`` is
    then a budget); otherwise run them all and pick once. No acceptance test (a planner never sees ground
    truth); the trajectory is not labelled ``graph_planner``. Returns ``(trajectory, '')``, or
    ``(None, why no seed passed)``.
    """
    if early_stop:
        traj, why, _ = _optimize_and_pick(seeds, start_q, goal_pose, checker, robot, config, accept=None, graph=False)
        return traj, why
    res = optimize(seeds, start_q, goal_pose, checker, config.optimizer, robot=robot)
    traj, why = _pick(res, checker, robot, config, accept=None, graph=False)
    if traj is not None:
        traj, _ = faster(traj, start_q, goal_pose, checker, robot, config, accept=None)
    return traj, why


def approach_seeds(robot: Robot, start: np.ndarray, goals: np.ndarray, distance: float) -> np.ndarray:
    """Seeds ``(G, T, 7)`` that go straight (in joint space) to a pre-goal ``distance`` [m] back along
    each goal's hand z axis, then straight in along it: the way into a pocket or a drawer, which
    straight lines to the goal cut through. Pre-goals come from :func:`~datagen.planning.bitstar.pregoals`."""
    q = pregoals(robot, goals, distance)
    return np.stack([resample_path(np.stack([start, pre, goal]), seed_profile()) for pre, goal in zip(q, goals)])


def score(q: np.ndarray, dt: np.ndarray, position_error: np.ndarray, rotation_error: np.ndarray,
          position_tol: float = 0.005, rotation_tol: float = np.radians(2.86)) -> np.ndarray:
    """The documented ranking of trajectories ``q (B, T, 7)`` at ``dt (B,)`` with final pose errors
    ``(B,)`` [m, rad]: duration + max|jerk| / 1000 + (δt / tol_t + δr / tol_r) / 10 -> ``(B,)``, lower is better."""
    jerk = np.stack([np.abs(finite_differences(qi, d)[2]).max() for qi, d in zip(q, dt)])
    return (q.shape[1] - 1) * dt + jerk / 1000.0 + (position_error / position_tol
                                                    + rotation_error / rotation_tol) / 10.0


def _optimize_and_pick(seeds: np.ndarray, start: np.ndarray, goal_pose: np.ndarray, checker: PlanningChecker,
                       robot: Robot, config: ExpertConfig, accept: Accept | None,
                       graph: bool) -> tuple[Trajectory | None, str, int]:
    """Optimise ``seeds (n, T, 7)`` from ``start (7,)`` to ``goal_pose (7,)``, looking for an acceptable
    seed every ``config.check_every`` iterations -> ``(trajectory | None, why not, iterations)``."""
    found: list[tuple[Trajectory | None, str]] = []

    def until(res: OptimizeResult) -> bool:
        found.append(_pick(res, checker, robot, config, accept, graph))
        return found[-1][0] is not None

    res = optimize(seeds, start, goal_pose, checker, config.optimizer, robot=robot, until=until,
                   check_every=config.check_every)
    if not found or found[-1][0] is None:
        found.append(_pick(res, checker, robot, config, accept, graph))
    traj, why = found[-1]
    n = int(res.iterations.max())
    if traj is not None:
        traj, n_faster = faster(traj, start, goal_pose, checker, robot, config, accept)
        n += n_faster
    return traj, why, n


def faster(traj: Trajectory, start: np.ndarray, goal_pose: np.ndarray, checker: PlanningChecker, robot: Robot,
           config: ExpertConfig, accept: Accept | None) -> tuple[Trajectory, int]:
    """``traj`` optimized again with its velocity and acceleration held to ``config.retime_fraction`` of
    the limits at ``config.retime_scales`` × its dt (one seed per scale, one batch), the trajectory
    re-timed by :func:`~datagen.planning.timing.choose_dt` -> ``(the best by :func:`score` of those that
    pass every check ``traj`` passed, or ``traj`` itself when none is better; iterations)``.

    The first solution's timing comes from the smoothness cost (a minimum-jerk-like profile whose
    velocity peaks at ~1.9× its mean); held below the limits at a shorter dt the optimizer flattens the
    peak into a plateau, so the same path is driven near the limits (cuRobo's fine-tune, Sundaralingam
    et al. 2023)."""
    if not config.retime_scales or config.retime_iterations <= 0:
        return traj, 0
    scales = np.asarray(config.retime_scales, dtype=np.float64)
    opt = replace(config.optimizer, iterations=config.retime_iterations, velocity_fraction=config.retime_fraction,
                  jerk_cap=config.retime_jerk)
    guess = plateau_resample(traj.q, robot.limits, config.retime_ramp) if config.retime_ramp else traj.q
    res = optimize(np.repeat(guess[None], len(scales), 0), start, goal_pose, checker, opt, robot=robot,
                   dt=scales * traj.dt, pin=config.retime_pin)
    position, rotation = pose_error(robot.ee_pose(traj.q[-1])[None], goal_pose[None])
    now = score(traj.q[None], np.array([traj.dt]), position, rotation, config.position_tol,
                np.radians(config.rotation_tol_deg))[0]
    better, _ = _pick(res, checker, robot, config, accept, traj.graph_planner, below=now)
    return better or traj, int(res.iterations.max())


def _pick(res: OptimizeResult, checker: PlanningChecker, robot: Robot, config: ExpertConfig, accept: Accept | None,
          graph: bool, below: float = np.inf) -> tuple[Trajectory | None, str]:
    """The best seed that passes every check and scores below ``below``, or None and why none did."""
    rot_tol = np.radians(config.rotation_tol_deg)
    pose_ok = (res.position_error <= config.position_tol) & (res.rotation_error <= rot_tol)
    limits_ok = robot.limits.within(res.q).all(axis=1) & (required_dt(res.q, robot.limits) <= DT_BOUNDS[1])
    ok = res.finite & pose_ok & limits_ok
    if not ok.any():
        if not res.finite.any():
            return None, "optimizer produced no finite trajectory"
        if not (res.finite & pose_ok).any():
            best = np.argmin(np.where(res.finite, res.position_error / config.position_tol
                                      + res.rotation_error / rot_tol, np.inf))
            return None, (f"no seed reached the goal pose (best {res.position_error[best] * 1000:.1f} mm, "
                          f"{np.degrees(res.rotation_error[best]):.2f}°)")
        return None, "no seed within the joint/velocity limits"
    idx = np.flatnonzero(ok)
    scores = score(res.q[idx], res.dt[idx], res.position_error[idx], res.rotation_error[idx], config.position_tol,
                   rot_tol)
    idx, scores = idx[scores < below], scores[scores < below]
    if len(idx) == 0:
        return None, "no seed scores better"
    order = idx[np.argsort(scores)]
    rejected = Counter()
    for i in order:
        if not checker.path_valid(densify(res.q[i], config.check_step)):
            rejected["planning collision"] += 1
            continue
        traj = Trajectory(q=res.q[i].copy(), dt=float(res.dt[i]), graph_planner=graph)
        if accept is not None:
            passed, reason = accept(traj)
            if not passed:
                rejected[f"ground truth: {reason}"] += 1
                continue
        return traj, ""
    return None, "rejected " + ", ".join(f"{k} ×{v}" for k, v in rejected.most_common())


def densify(q: np.ndarray, step: float) -> np.ndarray:
    """Waypoints ``q (T, 7)`` with straight-line points inserted so no joint moves more than ``step``
    [rad] between neighbours -> ``(N, 7)`` (the waypoints included)."""
    n = np.maximum(1, np.ceil(np.abs(np.diff(q, axis=0)).max(axis=1) / step).astype(int))  # (T-1,)
    seg = np.repeat(np.arange(len(q) - 1), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    return np.concatenate([q[seg] + frac[:, None] * (q[seg + 1] - q[seg]), q[-1:]])


def _check_problem(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    start = np.asarray(problem.start_q, dtype=np.float64)
    pose = np.asarray(problem.goal_pose, dtype=np.float64)
    if start.shape != (7,) or pose.shape != (7,):
        raise ValueError(f"expected start_q (7,) and goal_pose (7,), got {start.shape} and {pose.shape}")
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(pose))):
        raise ValueError("problem start_q or goal_pose contains NaN or inf")
    if abs(np.linalg.norm(pose[3:]) - 1.0) > 1e-3:
        raise ValueError(f"goal_pose quaternion must be unit length, got norm {np.linalg.norm(pose[3:]):.4f}")
    return start, pose


def _shoulder(robot: Robot) -> np.ndarray:
    """Position (3,) of joint 2's axis point: no joint before it moves it (joint 1 turns about z through it)."""
    return robot.fk(np.zeros(7))[robot.joint_frame[1], :3, 3]


def _reach(robot: Robot) -> float:
    """Upper bound [m] on the distance from the shoulder to the end-effector: the chain's link offsets summed."""
    i, total = robot.ee_index, 0.0
    while i != robot.joint_frame[1]:
        total += float(np.linalg.norm(robot.frames[i].origin[:3, 3]))
        i = robot.frames[i].parent
    return total


def _more_goals(robot: Robot, goal_pose: np.ndarray, goals: np.ndarray, checker: PlanningChecker,
                rng: np.random.Generator, n: int) -> np.ndarray:
    """``goals (G, 7)`` plus fresh collision-free IK solutions, distinct ones first -> ``(G', 7)``; with no
    goals yet, more rounds of fresh starts until one is found (:func:`~datagen.robot.ik.goal_solutions`)."""
    from datagen.robot.ik import GOAL_IK_ROUNDS, goal_solutions

    fresh = goal_solutions(robot, goal_pose, checker, rng, max_solutions=n, rounds=1 if len(goals) else GOAL_IK_ROUNDS)
    both = np.concatenate([goals, np.asarray(fresh, dtype=np.float64).reshape(-1, 7)])
    # keep configurations that differ by more than 0.05 rad somewhere
    keep: list[np.ndarray] = []
    for q in both:
        if all(np.abs(q - k).max() > 0.05 for k in keep):
            keep.append(q)
    return np.array(keep).reshape(-1, 7)
