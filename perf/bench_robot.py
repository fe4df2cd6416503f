"""Kinematics figures."""

import numpy as np

from datagen.robot.model import default_robot
from perf import bench, median_time


@bench("fk_12x32")
def fk_12x32():
    robot = default_robot()
    q = np.random.default_rng(0).uniform(robot.limits.lower, robot.limits.upper, (12, 32, 7))
    med, _ = median_time(lambda: robot.fk(q), n=50)
    return {"median_s": med, "n": 50, "configs": 384}
