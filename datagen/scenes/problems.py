"""Planning problems of a scene: MπNet's base problem plus the DiffusionSeeder 3N augmentation.

Per scene (N = ``n``):

- ``base`` — MπNet's problem: a goal pose sampled in a target region with the family's gripper
  orientation; the start either task-oriented (a pose in *another* region — another pocket, drawer
  or table/object top; for a merged cubby the same merged pocket) or neutral (MπNet's neutral
  configuration plus U(0, 0.25) rad per joint).
- ``near_start`` × (N − 1) — a new start pose: the base start's end-effector pose moved uniformly
  within a 0.3 m box (x, y, z), same orientation; the goal is the base goal.
- ``near_end`` × N — a new goal pose moved the same way around the base goal; the start is the base start.
- ``free_space`` × N — a new start and a new goal, both positions uniform in a 0.6 m cube centred
  between the base start and goal, keeping their orientations: pairs away from the task regions.

A box pose whose gripper collides is redrawn (up to ``BOX_RESAMPLES`` times; MπNet drops poses in
collision). Every pose is solved with collision-free IK (planning spheres, then the exact ground truth);
goals keep up to ``GOAL_SOLUTIONS`` distinct solutions as ``goal_ik``. Problems whose start or goal
has no solution, or whose start already meets the goal, are dropped and counted by reason.
Target poses are sampled for MπNet's ``right_gripper`` frame and stored as ``panda_hand`` poses.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np

from datagen.robot.model import NEUTRAL_Q, Robot, default_robot, right_gripper_to_hand
from datagen.robot.transforms import (
    invert_transform,
    matrix_to_pose,
    pose_error,
    pose_to_matrix,
    quat_to_matrix,
    rotation_about,
)
from datagen.world.scene import Scene, TargetRegion
from datagen.world.types import Problem

NEAR_BOX = 0.3  # m, side of the box around the base start / goal position
FREE_CUBE = 0.6  # m, side of the free-space cube
NEUTRAL_OFFSET = (0.0, 0.25)  # rad per joint added to NEUTRAL_Q (MπNet's "uniform" neutral)
P_NEUTRAL_START = 0.5
NEUTRAL_TRIES = 50
POSE_TRIES = 24  # candidate poses per base end before the region pair is given up
FIRST_CHUNK = 2  # poses solved together when looking for a base end; doubles after each miss
BASE_ATTEMPTS = 4  # region pairs tried for the base problem
BOX_RESAMPLES = 8  # poses drawn per augmented end until one has a collision-free gripper
GOAL_SOLUTIONS = 8
IK_STARTS = 32  # per goal pose: several distinct solutions are kept
START_IK_STARTS = 16  # per start pose: one solution is enough
IK_ITERS = 40  # measured: as many poses solved as with 100 iterations
START_AT_GOAL = (0.005, np.deg2rad(2.86))  # m, rad: the benchmark's success thresholds
IK_TOL = (1e-4, np.deg2rad(0.05))  # m, rad: FK(goal_q) must meet goal_pose this well
# Orientation noise per approach rule: (yaw, pitch, roll) ranges about the base frame's world
# axes, applied as Rz(yaw) Ry(pitch) Rx(roll) @ frame — MπNet's pocket, drawer and tabletop rules.
APPROACH_NOISE = {
    "pocket": ((-np.pi / 4, np.pi / 4), (0.0, 0.0), (0.0, 0.0)),
    "drawer": ((-np.pi / 4, np.pi / 4), (0.0, 0.0), (0.0, 0.0)),
    "top_down": ((-np.pi / 2, np.pi / 2), (-np.pi / 8, np.pi / 8), (-np.pi / 4, np.pi / 4)),
}
# Top-down targets are lifted above their surface with a density falling linearly with height
# (MπNet: most grasps close to the surface); other regions are sampled uniformly.
LINEAR_LIFT = frozenset({"top_down"})
MIN_REACHABLE = {"cubby": 2, "merged_cubby": 1, "tabletop": 1, "dresser": 2}
REACH_SAMPLES = 32  # poses drawn per region when checking a scene's reachability,
REACH_POSES = 6  # of which at most this many gripper-free ones are solved
REACH_STARTS = 8  # IK starts per pose there: one solution anywhere in the region is enough
DROP_REASONS = ("no_base_problem", "start_no_ik", "goal_no_ik", "start_at_goal", "ik_tolerance")


# ---------------------------------------------------------------------------------- pure sampling
def sample_region_poses(region: TargetRegion, rng: np.random.Generator, k: int) -> np.ndarray:
    """``k`` target poses in ``region`` with its family's orientation rule -> ``(k, 7)`` panda_hand poses."""
    if region.approach not in APPROACH_NOISE:
        raise ValueError(f"unknown approach {region.approach!r}: expected one of {sorted(APPROACH_NOISE)}")
    u = rng.uniform(-0.5, 0.5, (k, 3))
    if region.approach in LINEAR_LIFT:
        u[:, 2] = 0.5 - np.sqrt(rng.uniform(0.0, 1.0, k))  # 1 - sqrt(U) from the bottom face
    points = (u * region.dims) @ quat_to_matrix(region.quat).T + region.center
    (yaw, pitch, roll) = (rng.uniform(*r, k) for r in APPROACH_NOISE[region.approach])
    R = rotation_about("z", yaw) @ rotation_about("y", pitch) @ rotation_about("x", roll) \
        @ quat_to_matrix(region.frame_quat)
    T = np.zeros((k, 4, 4))
    T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = R, points, 1.0
    return right_gripper_to_hand(matrix_to_pose(T))


def region_weights(regions: tuple[TargetRegion, ...]) -> np.ndarray:
    """Probability of drawing each region: by footprint area on tabletops (MπNet samples table
    points uniformly), uniform otherwise (MπNet shuffles pockets and drawers) -> ``(R,)``."""
    w = np.array([r.dims[0] * r.dims[1] if r.approach in LINEAR_LIFT else 1.0 for r in regions])
    return w / w.sum()


# ---------------------------------------------------------------------------------- checks
GRIPPER_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")


def _gripper_spheres(robot: Robot, spheres) -> tuple[np.ndarray, np.ndarray]:
    """The planning spheres of the hand and fingers in the panda_hand frame: centres ``(G, 3)``,
    radii ``(G,)`` (the fingers are fixed, so they move rigidly with the hand)."""
    frames = robot.fk(NEUTRAL_Q)
    T_hand_world = invert_transform(frames[robot.ee_index])
    keep = np.isin(spheres.link, [robot.index[n] for n in GRIPPER_LINKS])
    T = T_hand_world @ frames[spheres.link[keep]]  # (G, 4, 4) link -> hand
    centers = np.einsum("gij,gj->gi", T[:, :3, :3], spheres.center[keep]) + T[:, :3, 3]
    return centers, spheres.radius[keep]


class ProblemChecks:
    """The collision tests a problem's ends must pass in one scene (built once per scene)."""

    def __init__(self, scene: Scene, robot: Robot | None = None):
        from datagen.collision.groundtruth import GroundTruthChecker
        from datagen.collision.planning import PlanningChecker

        self.scene = scene
        self.robot = robot or default_robot()
        self.planning = PlanningChecker(scene, self.robot)
        self.truth = GroundTruthChecker(scene, self.robot)
        self.gripper_centers, self.gripper_radii = _gripper_spheres(self.robot, self.planning.spheres)

    def valid(self, q: np.ndarray) -> np.ndarray:
        """``(N, 7)`` -> ``(N,)``: collision-free for the planning spheres and for the exact meshes."""
        ok = self.planning.config_valid(q)
        if ok.any():
            ok[ok] = self.truth.config_free(q[ok])
        return ok

    def gripper_free(self, poses: np.ndarray) -> np.ndarray:
        """``(P, 7)`` hand poses -> ``(P,)``: the hand's and fingers' planning spheres clear the
        obstacles — a cheap test before IK that rejects nothing ``valid`` would accept."""
        from datagen.world.sdf import primitive_sdf

        T = pose_to_matrix(poses)
        pts = np.einsum("pij,gj->pgi", T[:, :3, :3], self.gripper_centers) + T[:, None, :3, 3]
        d, _ = primitive_sdf(self.planning.primitives, pts.reshape(-1, 3))
        return (d.reshape(len(poses), -1) > self.gripper_radii).all(axis=1)

    def solve(self, poses: np.ndarray, rng: np.random.Generator, max_solutions: int,
              screened: bool = False, n_starts: int = IK_STARTS) -> list[np.ndarray]:
        """Collision-free IK of hand poses ``(P, 7)`` -> list of ``(S_i, 7)`` (S_i = 0 when none).
        Poses whose gripper collides are not solved (``screened``: the caller already filtered)."""
        from datagen.robot.ik import solve_ik_batch

        out = [np.zeros((0, 7)) for _ in range(len(poses))]
        free = np.arange(len(poses)) if screened else np.flatnonzero(self.gripper_free(poses))
        if len(free):
            sols = solve_ik_batch(self.robot, poses[free], rng, n_starts=n_starts, max_iters=IK_ITERS,
                                  max_solutions=max_solutions, valid=self.valid)
            for i, s in zip(free, sols):
                out[i] = np.asarray(s).reshape(-1, 7)
        return out


# ---------------------------------------------------------------------------------- problems
def _neutral_start(checks: ProblemChecks, rng: np.random.Generator) -> np.ndarray | None:
    lim = checks.robot.limits
    q = np.clip(NEUTRAL_Q + rng.uniform(*NEUTRAL_OFFSET, (NEUTRAL_TRIES, 7)), lim.lower, lim.upper)
    ok = np.flatnonzero(checks.valid(q))
    return q[ok[0]] if len(ok) else None


def _first_solved(checks, region, rng, max_solutions, n_starts) -> tuple[np.ndarray, np.ndarray] | None:
    """(pose (7,), solutions (S,7)) of the first of POSE_TRIES poses in ``region`` that IK solves,
    solving the gripper-free ones in batches of FIRST_CHUNK, 2 FIRST_CHUNK, ..."""
    poses = sample_region_poses(region, rng, POSE_TRIES)
    poses = poses[checks.gripper_free(poses)]
    i, chunk = 0, FIRST_CHUNK
    while i < len(poses):
        batch = poses[i:i + chunk]
        for pose, sols in zip(batch, checks.solve(batch, rng, max_solutions, screened=True, n_starts=n_starts)):
            if len(sols):
                return pose, sols
        i, chunk = i + chunk, 2 * chunk
    return None


def _pick_regions(scene: Scene, rng: np.random.Generator) -> tuple[int, int]:
    """(start region, goal region): different ones where the family has several, except a merged
    cubby whose start and goal share the merged pocket."""
    w = region_weights(scene.targets)
    g = int(rng.choice(len(w), p=w))
    if scene.kind == "merged_cubby" or len(w) == 1:
        return g, g
    w_other = w.copy()
    w_other[g] = 0.0
    return int(rng.choice(len(w), p=w_other / w_other.sum())), g


def _base_problem(checks: ProblemChecks, scene: Scene, rng: np.random.Generator):
    """(start_q (7,), goal_pose (7,), goal_ik (G,7)) of the base problem, or None."""
    for _ in range(BASE_ATTEMPTS):
        a, b = _pick_regions(scene, rng)
        start_q = _neutral_start(checks, rng) if rng.uniform() < P_NEUTRAL_START else None
        if start_q is None:
            start = _first_solved(checks, scene.targets[a], rng, 1, START_IK_STARTS)
            if start is None:
                continue
            start_q = start[1][0]
        goal = _first_solved(checks, scene.targets[b], rng, GOAL_SOLUTIONS, IK_STARTS)
        if goal is None:
            continue
        if _meets(checks.robot.ee_pose(start_q), goal[0]):
            continue
        return start_q, goal[0], goal[1]
    return None


def _free_poses_in_boxes(checks: ProblemChecks, poses: np.ndarray, sides: np.ndarray, rng) -> np.ndarray:
    """For each of ``poses (S, 7)``, the first of ``BOX_RESAMPLES`` copies translated uniformly
    within a cube of ``sides (S,)`` whose gripper is collision-free (MπNet drops poses in
    collision) -> ``(S, 7)``, a row of NaN where none is."""
    k = BOX_RESAMPLES
    cand = np.repeat(poses, k, axis=0)
    cand[:, :3] += rng.uniform(-0.5, 0.5, (len(cand), 3)) * np.repeat(sides, k)[:, None]
    ok = checks.gripper_free(cand).reshape(-1, k)
    first = np.argmax(ok, axis=1)
    out = cand.reshape(-1, k, 7)[np.arange(len(poses)), first]
    out[~ok.any(axis=1)] = np.nan
    return out


def _meets(pose: np.ndarray, goal: np.ndarray) -> bool:
    dt, dr = pose_error(pose, goal)
    return bool(dt < START_AT_GOAL[0] and dr < START_AT_GOAL[1])


def _check_inputs(scene, scene_index, n) -> None:
    if not isinstance(scene, Scene):
        raise ValueError(f"expected a datagen.world.scene.Scene, got {type(scene).__name__}")
    if not scene.targets:
        raise ValueError(f"scene of kind {scene.kind!r} has no target regions to draw problems from")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise ValueError(f"n (problems per origin) must be a positive integer, got {n!r}")
    if isinstance(scene_index, bool) or not isinstance(scene_index, (int, np.integer)) or scene_index < 0:
        raise ValueError(f"scene_index must be a non-negative integer, got {scene_index!r}")


def make_problems(scene: Scene, scene_index: int, rng: np.random.Generator, n: int = 5,
                  robot: Robot | None = None) -> tuple[list[Problem], dict[str, int]]:
    """Up to 3 ``n`` problems of ``scene`` (see the module docstring) and the drop counts by reason.

    Problems come in origin order (ORIGINS): base, near_start, near_end, free_space. Each kept one
    is collision-free (planning spheres and ground truth) at ``start_q`` and every ``goal_ik``
    row, ``goal_ik[0] == goal_q`` and FK(``goal_q``) meets ``goal_pose`` to 0.1 mm / 0.05°.
    """
    _check_inputs(scene, scene_index, n)
    checks = ProblemChecks(scene, robot)
    drops: Counter = Counter()
    base = _base_problem(checks, scene, rng)
    if base is None:
        return [], {"no_base_problem": 3 * n}
    start_q, goal_pose, goal_ik = base
    start_pose = checks.robot.ee_pose(start_q)
    center = (start_pose + goal_pose) / 2
    centers = np.array([start_pose] * (n - 1) + [goal_pose] * n + [np.concatenate([center[:3], start_pose[3:]])] * n
                       + [np.concatenate([center[:3], goal_pose[3:]])] * n)
    sides = np.array([NEAR_BOX] * (2 * n - 1) + [FREE_CUBE] * (2 * n))
    poses = _free_poses_in_boxes(checks, centers, sides, rng)
    found = np.isfinite(poses).all(axis=1)
    is_start = np.zeros(len(poses), bool)
    is_start[:n - 1] = is_start[2 * n - 1:3 * n - 1] = True
    sols = [np.zeros((0, 7)) for _ in poses]
    for which, most, starts in ((is_start, 1, START_IK_STARTS), (~is_start, GOAL_SOLUTIONS, IK_STARTS)):
        idx = np.flatnonzero(found & which)
        for i, s in zip(idx, checks.solve(poses[idx], rng, most, screened=True, n_starts=starts)):
            sols[i] = s
    near_start, near_end = sols[:n - 1], sols[n - 1:2 * n - 1]
    free_starts, free_goals = sols[2 * n - 1:3 * n - 1], sols[3 * n - 1:]

    # (origin, start solutions, goal pose, goal solutions) per candidate
    candidates = [("base", start_q[None], goal_pose, goal_ik)]
    candidates += [("near_start", s, goal_pose, goal_ik) for s in near_start]
    candidates += [("near_end", start_q[None], poses[n - 1 + i], g) for i, g in enumerate(near_end)]
    candidates += [("free_space", s, poses[3 * n - 1 + i], g) for i, (s, g) in
                   enumerate(zip(free_starts, free_goals))]
    problems = []
    for origin, starts, gpose, gik in candidates:
        reason = _drop_reason(checks.robot, starts, gpose, gik)
        if reason:
            drops[reason] += 1
            continue
        problems.append(Problem(scene=int(scene_index), start_q=starts[0].copy(), goal_pose=gpose.copy(),
                                goal_q=gik[0].copy(), goal_ik=gik.copy(), origin=origin))
    return problems, dict(drops)


def _drop_reason(robot: Robot, starts: np.ndarray, goal_pose: np.ndarray, goal_ik: np.ndarray) -> str:
    if len(starts) == 0:
        return "start_no_ik"
    if len(goal_ik) == 0:
        return "goal_no_ik"
    if _meets(robot.ee_pose(starts[0]), goal_pose):
        return "start_at_goal"
    dt, dr = pose_error(robot.ee_pose(goal_ik[0]), goal_pose)
    if dt > IK_TOL[0] or dr > IK_TOL[1]:
        return "ik_tolerance"
    return ""


# ---------------------------------------------------------------------------------- scenes
def reachable_scene(scene: Scene, rng: np.random.Generator, robot: Robot | None = None) -> Scene | None:
    """``scene`` keeping only the target regions where one of ``REACH_POSES`` gripper-free poses
    (out of ``REACH_SAMPLES`` drawn) has a collision-free IK solution; None when fewer remain than
    the family's problems need (two different pockets / drawers, or one region)."""
    checks = ProblemChecks(scene, robot)
    poses, owner = [], []
    for k, r in enumerate(scene.targets):
        cand = sample_region_poses(r, rng, REACH_SAMPLES)
        cand = cand[checks.gripper_free(cand)][:REACH_POSES]
        poses.append(cand)
        owner += [k] * len(cand)
    sols = checks.solve(np.concatenate(poses), rng, 1, screened=True, n_starts=REACH_STARTS)
    solved = np.zeros(len(scene.targets), bool)
    solved[[o for o, s in zip(owner, sols) if len(s)]] = True
    if solved.sum() < MIN_REACHABLE.get(scene.kind, 1):
        return None
    return dataclasses.replace(scene, targets=tuple(r for r, ok in zip(scene.targets, solved) if ok))
