"""The planner protocol: a planner is any object with ``plan(query) -> Plan | (waypoints, dt) | None``.

A planner gets the start, the goal *pose* and the observation — never the dataset's goal IK
solutions and never ground truth. cuRobo and the paper's seeders solve IK themselves, so handing
out the dataset's IK would favour planners that cannot; every planner here does its own IK.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from datagen.robot.model import Robot
from datagen.world.scene import Scene
from datagen.world.types import View

DOF = 7
MIN_WAYPOINTS = 4  # jerk needs four waypoints (third backward difference)
# The most waypoints a plan may have: 100x the longest expert trajectory (32 waypoints, so 3 200) rounded
# up. Past it a plan fails as ``too_long`` before anything is computed on it: scoring is FK and a mesh
# check per waypoint, and a plugin returning millions would cost the benchmark's own process minutes and
# gigabytes that no per-worker limit covers.
MAX_WAYPOINTS = 10_000
# Phase keys that are perception (observation -> collision model), not planning: plan time excludes them.
PERCEPTION_PHASES = ("perception",)


@dataclass(frozen=True)
class Query:
    """One planning problem as a planner sees it.

    ``problem`` the problem's index in the dataset; ``start_q (7,)``; ``goal_pose (7,)`` xyz + wxyz of
    ``panda_hand`` in the base frame; ``robot`` the :class:`datagen.robot.model.Robot`; ``views`` the depth
    observation (one or more :class:`View`); ``scene`` the true primitives in ``--observation mesh``
    mode, else None; ``seed`` the problem's seed, for planners that sample
    (``numpy.random.default_rng(query.seed)``); ``timeout`` the runner's budget [s] for this query.
    """

    problem: int
    start_q: np.ndarray
    goal_pose: np.ndarray
    robot: Robot
    views: tuple[View, ...] = ()
    scene: Scene | None = None
    seed: int = 0
    timeout: float = float("inf")


@dataclass(frozen=True)
class Plan:
    """A planner's answer: ``waypoints (T, 7)`` at a uniform step ``dt`` [s], T >= 4; ``phase_times``
    optional named durations [s] inside ``plan`` (key ``"perception"`` = ESDF / mesh build, excluded
    from plan time)."""

    waypoints: np.ndarray
    dt: float
    phase_times: dict[str, float] = field(default_factory=dict)


class PlanError(ValueError):
    """A planner output the benchmark cannot score, or a query the planner declines; ``reason`` is the
    failure code, the message its detail."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


def no_solution(detail: str) -> PlanError:
    """What a planner raises when it finds nothing, saying why: recorded as ``no_solution`` with ``detail``
    (returning None records it with an empty detail)."""
    return PlanError("no_solution", detail)


def as_plan(out, wall: float = float("inf")) -> Plan | None:
    """Normalise a planner's return value; None means "no solution". ``wall`` [s] the runner's wall time
    of the ``plan`` call, which the planner's phase times must fit in.

    Raises :class:`PlanError` with reason ``too_long`` (more than :data:`MAX_WAYPOINTS` waypoints, told
    from the shape or length before any array is made), ``wrong_shape`` (not (T>=4, 7), not a Plan or
    pair, complex waypoints or dt, phase times not finite non-negative reals or summing past ``wall``),
    ``nan`` (non-finite waypoints) or ``bad_dt`` (dt not a positive finite number).
    """
    if out is None:
        return None
    if isinstance(out, Plan):
        waypoints, dt, phases = out.waypoints, out.dt, dict(out.phase_times)
    elif isinstance(out, tuple) and len(out) == 2:
        (waypoints, dt), phases = out, {}
    else:
        raise PlanError("wrong_shape", f"expected a Plan or a (waypoints, dt) pair, got {type(out).__name__}")
    check_size(waypoints)
    # numpy would cast complex to real, silently dropping the imaginary part
    if np.iscomplexobj(waypoints) or np.iscomplexobj(dt):
        raise PlanError("wrong_shape", "waypoints and dt must be real, got complex values")
    try:
        q = np.array(waypoints, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise PlanError("wrong_shape", f"waypoints are not a numeric array: {e}") from None
    if q.ndim != 2 or q.shape[1] != DOF or q.shape[0] < MIN_WAYPOINTS:
        raise PlanError("wrong_shape", f"expected waypoints of shape (T>={MIN_WAYPOINTS}, 7), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise PlanError("nan", f"waypoints contain NaN or inf ({int(np.sum(~np.isfinite(q)))} values)")
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise PlanError("bad_dt", f"dt must be a number, got {type(dt).__name__}") from None
    if not (np.isfinite(dt) and dt > 0):
        raise PlanError("bad_dt", f"dt must be positive and finite, got {dt}")
    try:
        if any(np.iscomplexobj(v) for v in phases.values()):
            raise TypeError
        phases = {str(k): float(v) for k, v in phases.items()}
    except (TypeError, ValueError, AttributeError):
        raise PlanError("wrong_shape", "phase_times must map names to seconds") from None
    for k, v in phases.items():
        if not (np.isfinite(v) and v >= 0):
            raise PlanError("wrong_shape", f"phase_times[{k!r}] must be finite and >= 0 s, got {v}")
    # a phase longer than the call itself would zero plan time (plan time = wall - perception)
    if sum(phases.values()) > wall:
        raise PlanError("wrong_shape", f"phase_times sum to {sum(phases.values()):.6g} s, more than the "
                                       f"{wall:.6g} s plan() took")
    return Plan(q, dt, phases)


def check_size(waypoints) -> None:
    """Refuse waypoints longer than :data:`MAX_WAYPOINTS` (``too_long``) or with rows not of 7 values
    (``wrong_shape``), from their shape or lengths alone: nothing the size of the input is made."""
    shape = getattr(waypoints, "shape", None)
    if isinstance(shape, tuple) and all(isinstance(n, (int, np.integer)) for n in shape):
        n, rows_ok = (int(shape[0]) if shape else 0), len(shape) == 2 and shape[1] == DOF
    else:
        try:
            n = len(waypoints)
        except TypeError:
            return  # not a sequence: the conversion below says so
        rows_ok = None
    if n > MAX_WAYPOINTS:
        raise PlanError("too_long", f"{n} waypoints, more than the {MAX_WAYPOINTS} a plan may have "
                                    "(100x the longest expert trajectory)")
    if rows_ok is None:
        rows_ok = all(isinstance(r, (list, tuple, np.ndarray)) and len(r) == DOF for r in waypoints)
    if not rows_ok:
        got = shape if shape is not None else f"{n} rows, not all of {DOF} values"
        raise PlanError("wrong_shape", f"expected waypoints of shape (T>={MIN_WAYPOINTS}, 7), got {got}")


def split_times(wall: float, phases: dict[str, float]) -> tuple[float, float]:
    """``(plan_time, total_time)`` [s] from the runner's wall time of ``plan`` and the planner's phases."""
    perception = sum(phases.get(k, 0.0) for k in PERCEPTION_PHASES)
    return float(np.clip(wall - perception, 0.0, wall)), float(wall)
