"""Problem sets in the formats researchers exchange: MπNet's HDF5 and robometrics / cuRobo YAML.

Readers return an :class:`ImportedSet`; writers take the same. Frames: files may carry goals in MπNet's
``right_gripper`` frame; inside seeder every goal is ``panda_hand``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from datagen.world.scene import KINDS, Scene
from datagen.world.types import Problem

# Other tools' Panda models differ from our joint limits by a few hundredths of a radian (MotionBenchMaker's
# table_under_pick 0003 has a goal joint 4 at -0.0428 rad, 0.027 rad past our -0.0698): such a
# configuration is imported and flagged. Further out than this it is no limit difference but broken input.
LIMIT_SLACK = 0.1  # rad
# A goal_ik row must reach goal_pose as a benchmark success must (translation [m], rotation [rad]).
GOAL_TOL = (0.005, 0.05)


class FormatError(ValueError):
    """A file that does not follow the format it claims; the message names the problem."""


@dataclass(frozen=True)
class ImportedSet:
    """Scenes and problems read from a file.

    ``labels (P,)`` the problem-set name of each problem (robometrics set, or MπNet
    ``<scene_type>_<problem_type>``); ``trajectories`` ``(P, T, 7)`` where the file has them, else None.
    """

    scenes: list[Scene]
    problems: list[Problem]
    labels: list[str]
    trajectories: np.ndarray | None = None


def numbers(x, n: int, what: str) -> np.ndarray:
    """``x`` as ``(n,)`` finite float64 numbers, or a :class:`FormatError` naming ``what`` and the value."""
    try:
        v = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise FormatError(f"{what}: expected {n} numbers, got {x!r}") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise FormatError(f"{what}: expected {n} finite numbers, got {x!r}")
    return v


def kind_of_label(label: str) -> str:
    """Our scene family for a set or scene-type name (longest matching prefix), else ``external``."""
    for kind in sorted(KINDS, key=len, reverse=True):
        if label == kind or label.startswith(kind + "_"):
            return kind
    return "external"


def group_scenes(keys: list[bytes]) -> tuple[list[int], np.ndarray]:
    """Rows with identical obstacle bytes share a scene: first row of each scene, and row -> scene ``(N,)``."""
    first: dict[bytes, int] = {}
    owner = np.empty(len(keys), np.int64)
    firsts: list[int] = []
    for i, k in enumerate(keys):
        if k not in first:
            first[k] = len(firsts)
            firsts.append(i)
        owner[i] = first[k]
    return firsts, owner


def checked(data: ImportedSet, path: str, robot=None) -> ImportedSet:
    """``data`` with every quaternion normalised, after refusing with a one-line FormatError, naming the
    problem as ``<path>: <label>[<k-th of its set>]``, what no file can mean: a non-finite number, a
    zero quaternion (goal or obstacle), a start, goal_ik row or trajectory waypoint more than
    :data:`LIMIT_SLACK` outside the joint limits, or a goal_ik row missing goal_pose by more than
    :data:`GOAL_TOL`. Configurations outside the limits by less are kept (the importer flags them).
    """
    from datagen.robot.model import default_robot
    from datagen.robot.transforms import pose_error

    robot = robot or default_robot()
    lim = robot.limits
    seen: dict[str, int] = {}
    where = []
    for label in data.labels:
        where.append(f"{path}: {label}[{seen.get(label, 0)}]")
        seen[label] = seen.get(label, 0) + 1

    def refuse_far_out(what: str, q: np.ndarray, j: int) -> None:
        q = np.asarray(q, float).reshape(-1, 7)
        if not np.all(np.isfinite(q)):
            raise FormatError(f"{where[j]}: {what} is not finite")
        out = np.maximum(lim.lower - q, q - lim.upper)  # > 0 outside, by so much [rad]
        if out.max(initial=0.0) > LIMIT_SLACK:
            i, k = np.unravel_index(np.argmax(out), out.shape)
            row = f" {i}" if len(q) > 1 else ""
            raise FormatError(f"{where[j]}: {what}{row} has joint {k + 1} at {q[i, k]:.4f} rad, "
                              f"{out[i, k]:.3f} rad outside the limits [{lim.lower[k]:.4f}, {lim.upper[k]:.4f}]")

    problems = []
    for j, p in enumerate(data.problems):
        if not np.all(np.isfinite(p.goal_pose)):
            raise FormatError(f"{where[j]}: goal pose is not finite")
        norm = np.linalg.norm(p.goal_pose[3:])
        if norm < 1e-6:
            raise FormatError(f"{where[j]}: goal orientation is a zero quaternion")
        refuse_far_out("start", p.start_q, j)
        if len(p.goal_ik):
            refuse_far_out("goal_ik", p.goal_ik, j)
        goal = np.concatenate([p.goal_pose[:3], p.goal_pose[3:] / norm])
        if len(p.goal_ik):
            mm, rad = pose_error(robot.ee_pose(np.asarray(p.goal_ik, float).reshape(-1, 7)), goal)
            bad = (mm > GOAL_TOL[0]) | (rad > GOAL_TOL[1])
            if bad.any():
                i = int(np.argmax(bad))
                raise FormatError(f"{where[j]}: goal_ik {i} misses the goal pose by {mm[i] * 1e3:.1f} mm, "
                                  f"{np.degrees(rad[i]):.1f} deg")
        if data.trajectories is not None:
            refuse_far_out("trajectory waypoint", data.trajectories[j], j)
        problems.append(replace(p, goal_pose=goal))
    scenes = []
    for s, scene in enumerate(data.scenes):
        quats = {}
        for name in ("cuboid_quats", "cylinder_quats"):
            q = np.asarray(getattr(scene, name), float).reshape(-1, 4)
            n = np.linalg.norm(q, axis=-1, keepdims=True)
            if not np.all(np.isfinite(q)) or np.any(n < 1e-6):
                owner = next(where[j] for j, p in enumerate(data.problems) if p.scene == s)
                raise FormatError(f"{owner}: an obstacle orientation ({name}) is a zero or non-finite quaternion")
            quats[name] = q / n
        scenes.append(replace(scene, **quats))
    return replace(data, scenes=scenes, problems=problems)
