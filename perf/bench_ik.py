"""IK figures: one pose with 32 starts, and a batch of poses solved together."""

import time

import numpy as np

from datagen.robot.ik import solve_ik, solve_ik_batch
from datagen.robot.model import default_robot
from perf import bench, median_time


def reachable_poses(n: int, seed: int) -> np.ndarray:
    robot = default_robot()
    q = np.random.default_rng(seed).uniform(robot.limits.lower, robot.limits.upper, (n, 7))
    return robot.ee_pose(q)


@bench("ik_pose_32_starts")
def ik_pose_32_starts():
    """Median over 40 reachable poses of one solve (32 starts, up to 8 distinct solutions)."""
    robot = default_robot()
    poses = reachable_poses(40, 11)
    times, cpu, solved = [], [], 0
    for i, pose in enumerate(poses):
        def solve(i=i, pose=pose):
            return solve_ik(robot, pose, np.random.default_rng(i))

        times.append(median_time(solve, n=3, warmup=1)[0])
        cpu.append(median_time(solve, n=3, warmup=0, clock=time.process_time)[0])
        solved += len(solve()) > 0
    return {"median_s": float(np.median(times)), "n": len(poses), "p90_s": float(np.percentile(times, 90)),
            "cpu_median_s": float(np.median(cpu)), "solved": solved / len(poses)}


@bench("ik_batch_100_poses")
def ik_batch_100_poses():
    """100 poses in one batched call (32 starts each, up to 8 solutions): time per pose."""
    robot = default_robot()
    poses = reachable_poses(100, 12)
    def solve():
        return solve_ik_batch(robot, poses, np.random.default_rng(0))

    med, _ = median_time(solve, n=3, warmup=1)
    cpu, _ = median_time(solve, n=3, warmup=0, clock=time.process_time)
    return {"median_s": med / len(poses), "n": 3, "poses": len(poses), "per": "pose",
            "cpu_median_s": cpu / len(poses)}
