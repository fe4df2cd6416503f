"""Scoring a plan against ground truth: exact meshes, limits at the planner's own timing, goal error,
jerk and duration. The planner's own collision model plays no part."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from datagen.derivatives import finite_differences
from datagen.timing import toppra_duration
from datagen.transforms import pose_error

if TYPE_CHECKING:
    from datagen.groundtruth import GroundTruthChecker
    from datagen.robot import Robot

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
    ``success_loose`` uses δ'. Times [s]; ``optimal_time`` is toppra's time-optimal duration of the
    same path under velocity and acceleration limits.
    """

    success: bool
    success_loose: bool
    collision: bool
    failure: str
    waypoint: float | None
    penetration: float
    translation_error_mm: float
    orientation_error_deg: float
    max_jerk: float
    motion_time: float
    optimal_time: float


def pose_errors(robot: Robot, q: np.ndarray, goal_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation [mm] and orientation [deg] error of ``panda_hand`` at ``q (..., 7)`` vs ``goal_pose (..., 7)``
    (:func:`datagen.transforms.pose_error` in the units of the thresholds)."""
    metres, radians = pose_error(robot.ee_pose(q), goal_pose)
    return 1000.0 * metres, np.degrees(radians)


def max_jerk(q: np.ndarray, dt: float) -> float:
    """Max |jerk| [rad/s³] over all steps and joints of ``q (T, 7)`` at step ``dt``."""
    return float(np.abs(finite_differences(q, dt)[2]).max())


def score_plan(checker: GroundTruthChecker, robot: Robot, waypoints: np.ndarray, dt: float, goal_pose: np.ndarray,
               thresholds: Thresholds = DELTA, loose: Thresholds = DELTA_LOOSE) -> Score:
    """Score ``waypoints (T, 7)`` at step ``dt`` with a ``GroundTruthChecker`` of the problem's scene."""
    q = np.asarray(waypoints, float)
    check = checker.check_trajectory(q, dt=dt)
    try:
        optimal = toppra_duration(q, robot.limits)
    except RuntimeError:  # toppra found no parametrisation: the column stays empty, the verdict stands
        optimal = float("nan")
    mm, deg = (float(x) for x in pose_errors(robot, q[-1], goal_pose))
    failure = check.reason
    if check.ok and not thresholds.met(mm, deg):
        failure = "goal_translation" if mm >= thresholds.translation_mm else "goal_orientation"
    return Score(
        success=failure == "",
        success_loose=bool(check.ok) and loose.met(mm, deg),
        collision=check.reason in CONTACTS,
        failure=failure,
        waypoint=None if check.ok else float(check.waypoint),
        penetration=float(check.penetration or 0.0),
        translation_error_mm=mm,
        orientation_error_deg=deg,
        max_jerk=max_jerk(q, dt),
        motion_time=float((len(q) - 1) * dt),
        optimal_time=optimal,
    )
