"""The data that flows between stages: problems, trajectories and depth views."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ORIGINS = ("base", "near_start", "near_end", "free_space")
T_WAYPOINTS = 32


@dataclass(frozen=True)
class Problem:
    """A planning problem in one scene.

    ``start_q (7,)``; ``goal_pose (7,)`` xyz + wxyz of ``panda_hand`` in the base frame;
    ``goal_q (7,)`` the IK solution used; ``goal_ik (G, 7)`` all collision-free IK solutions kept
    (goal seeds for the optimizer, ``goal_ik[0] == goal_q``); ``origin`` one of ORIGINS.
    """

    scene: int
    start_q: np.ndarray
    goal_pose: np.ndarray
    goal_q: np.ndarray
    goal_ik: np.ndarray
    origin: str


@dataclass(frozen=True)
class Trajectory:
    """``q (T, 7)`` waypoints at a uniform time step ``dt`` [s]; ``graph_planner`` marks BIT* seeds."""

    q: np.ndarray
    dt: float
    graph_planner: bool = False


@dataclass(frozen=True)
class View:
    """A depth image and its camera.

    ``depth (H, W)`` metric z-depth [m] (0 = no return); ``K (3, 3)`` intrinsics; ``T_base_cam (4, 4)``
    camera-to-base transform, OpenCV axes (x right, y down, z forward).
    """

    depth: np.ndarray
    K: np.ndarray
    T_base_cam: np.ndarray
