"""Importing this module builds the expert's one-time state: the collision kernels' compiled code and the
robot's ground-truth geometry. A fork server that preloads it hands that state to every solver child,
which otherwise spends about 1 s of CPU on it before its first problem (numba cache loading, trimesh's
oriented boxes), ≈ 0.045 core-s per stored problem at 22 problems a batch."""

import numpy as np

from datagen.collision.groundtruth import robot_geometry
from datagen.collision.planning import PlanningChecker
from datagen.robot.model import default_robot
from datagen.world.scene import Scene

_checker = PlanningChecker(Scene.from_primitives("empty"))
_checker.config_distance(np.zeros((1, 7)))
_checker.trajectory_cost(np.zeros((1, 8, 7)))
robot_geometry(default_robot())
del _checker
