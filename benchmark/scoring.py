"""Scoring a plan against ground truth: exact meshes, limits at the planner's own timing from rest to
rest, goal error, jerk, path lengths and duration. The planner's own collision model plays no part.

A plan is scored as a robot executes it: at rest before its first waypoint and after its last
(:func:`datagen.robot.derivatives.at_rest`), as cuRobo's trajectories start and end. A constant-velocity plan
thus has the acceleration and jerk of leaving rest at full speed; the figures between the waypoints
alone are kept as ``max_jerk_interior``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from datagen.planning.timing import toppra_duration
from datagen.robot.derivatives import REST_PAD, at_rest, finite_differences
from datagen.robot.transforms import pose_error

if TYPE_CHECKING:
    from datagen.collision.groundtruth import GroundTruthChecker
    from datagen.robot.model import Robot

# Failure codes from the ground-truth check that are contacts (the `collision` column).
CONTACTS = ("collision", "self_collision")


@dataclass(frozen=True)
class Thresholds:
    """Goal tolerance: translation [mm] and orientation [deg], both strict (error < threshold)."""

    translation_mm: float = 5.0
    orientation_deg: float = 2.86

    def met(self, translation_mm: float, orientation_deg: float) -> bool:
        return translation_mm < self.translation_mm and orientation_deg < self.orientation_deg


DELTA = Thresholds(5.0, 2.86)  # the paper's success criterion
DELTA_LOOSE = Thresholds(10.0, 15.0)  # MπNet's δ'


@dataclass(frozen=True)
class Score:
    """Ground-truth verdict on one plan.

    ``failure`` is '' on success, else the first reason: a ground-truth reason (collision,
    self_collision, joint_limits, velocity, acceleration, jerk) or goal_translation / goal_orientation.
    ``waypoint`` the first failing (fractional) waypoint of the ground-truth check, None when it passed.
    ``collision`` whether the path touches the world or itself anywhere (also past an earlier limit
    failure); ``contacts`` the (link, obstacle or link) pairs touching at its first contact, at
    ``contact_waypoint`` (fractional; None without contact), ``penetration_mm`` the deepest there.
    ``success_loose`` uses δ'. ``max_jerk`` [rad/s³] as executed (rest to rest), ``max_jerk_interior``
    between the waypoints only. Path lengths: joint space [rad], ``panda_hand`` position [m] and
    orientation [rad]. Times [s]; ``optimal_time`` is toppra's time-optimal duration of the same path
    under velocity and acceleration limits.
    """

    success: bool
    success_loose: bool
    collision: bool
    failure: str
    waypoint: float | None
    contacts: tuple[tuple[str, str], ...]
    contact_waypoint: float | None
    penetration_mm: float
    translation_error_mm: float
    orientation_error_deg: float
    max_jerk: float
    max_jerk_interior: float
    path_length_joint_rad: float
    path_length_position_m: float
    path_length_orientation_rad: float
    motion_time: float
    optimal_time: float


def pose_errors(robot: Robot, q: np.ndarray, goal_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation [mm] and orientation [deg] error of ``panda_hand`` at ``q (..., 7)`` vs ``goal_pose (..., 7)``
    (:func:`datagen.robot.transforms.pose_error` in the units of the thresholds)."""
    metres, radians = pose_error(robot.ee_pose(q), goal_pose)
    return 1000.0 * metres, np.degrees(radians)


def max_jerk(q: np.ndarray, dt: float, rest_to_rest: bool = True) -> float:
    """Max |jerk| [rad/s³] over all steps and joints of ``q (T, 7)`` at step ``dt`` [s]: as executed,
    leaving rest before the first waypoint and coming to rest after the last (``rest_to_rest``), or
    between the waypoints only."""
    return float(np.abs(finite_differences(at_rest(q, REST_PAD if rest_to_rest else 0), dt)[2]).max())


def path_length_joint_rad(q: np.ndarray) -> np.ndarray:
    """Joint-space path length [rad] of ``q (..., T, 7)`` -> ``(...)``: the sum of the steps' Euclidean
    norms (cuRobo's ``cspace_path_length``, NVlabs/curobo benchmark/curobo_benchmark.py)."""
    return np.linalg.norm(np.diff(np.asarray(q, float), axis=-2), axis=-1).sum(axis=-1)


def path_length_position_m(poses: np.ndarray) -> np.ndarray:
    """Position path length [m] of poses ``(..., T, 7)`` (xyz + wxyz) -> ``(...)``: the sum of the
    steps' distances (robometrics' ``eef_position_path_length``, robometrics/evaluator.py)."""
    poses = np.asarray(poses, float)
    return pose_error(poses[..., 1:, :], poses[..., :-1, :])[0].sum(axis=-1)


def path_length_orientation_rad(poses: np.ndarray) -> np.ndarray:
    """Orientation path length [rad] of poses ``(..., T, 7)`` -> ``(...)``: the sum of the steps'
    rotation angles (robometrics' ``eef_orientation_path_length``, there in degrees)."""
    poses = np.asarray(poses, float)
    return pose_error(poses[..., 1:, :], poses[..., :-1, :])[1].sum(axis=-1)


def score_plan(checker: GroundTruthChecker, robot: Robot, waypoints: np.ndarray, dt: float, goal_pose: np.ndarray,
               thresholds: Thresholds = DELTA, loose: Thresholds = DELTA_LOOSE) -> Score:
    """Score ``waypoints (T, 7)`` at step ``dt`` with a ``GroundTruthChecker`` of the problem's scene."""
    q = np.asarray(waypoints, float)
    check = checker.check_trajectory(q, dt=dt, rest_to_rest=True)
    # the verdict stops at the first failure; contacts past a limit failure (a straight line leaving
    # rest too fast at waypoint 1) are looked for along the path alone, so `collision` is the path's
    contact = check if check.ok or check.reason in CONTACTS else checker.check_trajectory(q)
    try:
        optimal = toppra_duration(q, robot.limits)
    except RuntimeError:  # toppra found no parametrisation: the column stays empty, the verdict stands
        optimal = float("nan")
    mm, deg = (float(x) for x in pose_errors(robot, q[-1], goal_pose))
    hand = robot.ee_pose(q)
    failure = check.reason
    if check.ok and not thresholds.met(mm, deg):
        failure = "goal_translation" if mm >= thresholds.translation_mm else "goal_orientation"
    return Score(
        success=failure == "",
        success_loose=bool(check.ok) and loose.met(mm, deg),
        collision=contact.reason in CONTACTS,
        failure=failure,
        waypoint=None if check.ok else float(check.waypoint),
        contacts=contact.bodies if contact.reason in CONTACTS else (),
        contact_waypoint=float(contact.waypoint) if contact.reason in CONTACTS else None,
        penetration_mm=1000.0 * float(contact.penetration or 0.0),
        translation_error_mm=mm,
        orientation_error_deg=deg,
        max_jerk=max_jerk(q, dt),
        max_jerk_interior=max_jerk(q, dt, rest_to_rest=False),
        path_length_joint_rad=float(path_length_joint_rad(q)),
        path_length_position_m=float(path_length_position_m(hand)),
        path_length_orientation_rad=float(path_length_orientation_rad(hand)),
        motion_time=float((len(q) - 1) * dt),
        optimal_time=optimal,
    )


def failure_detail(score: Score, thresholds: Thresholds = DELTA) -> str:
    """What went wrong with a scored plan, in words ('' on success): which link hit which obstacle (or
    link) at which waypoint and how deep [mm], the limit first exceeded and where, or how far the hand
    ended from the goal; a contact past an earlier limit failure is said too."""
    parts = []
    if score.failure in ("goal_translation", "goal_orientation"):
        parts.append(f"hand {score.translation_error_mm:.1f} mm, {score.orientation_error_deg:.2f}° from the goal "
                     f"(δ {thresholds.translation_mm:g} mm, {thresholds.orientation_deg:g}°)")
    elif score.failure and score.failure not in CONTACTS and score.waypoint is not None:
        parts.append(f"{score.failure.replace('_', ' ')} exceeded at waypoint {score.waypoint:.1f}")
    if score.contacts:
        (link, other), more = score.contacts[0], len(score.contacts) - 1
        parts.append(f"{link} hits {other} at waypoint {score.contact_waypoint:.1f}, {score.penetration_mm:.1f} mm "
                     "deep" + (f" (+{more} more pair{'s' * (more > 1)})" if more else ""))
    return "; ".join(parts)
