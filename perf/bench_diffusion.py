"""Diffusion-seeder figures (default CPU model, one torch thread): sampling, one training step."""

import numpy as np

from perf import bench, median_time


def _setup(batch: int):
    import torch

    from datagen.robot import NEUTRAL_Q, default_robot
    from datagen.types import View
    from diffusion.config import TrainConfig
    from diffusion.trainer import Trainer
    from render.cameras import intrinsics, look_at

    torch.set_num_threads(1)
    robot = default_robot()
    trainer = Trainer(TrainConfig(batch=batch), robot, "cpu")
    rng = np.random.default_rng(0)
    view = View(depth=rng.uniform(0.5, 2.0, (256, 256)).astype(np.float32), K=intrinsics(256),
                T_base_cam=look_at(np.array([1.6, 0.0, 1.0]), np.array([0.5, 0.0, 0.3])))
    q0 = NEUTRAL_Q + rng.uniform(-0.5, 0.5, (batch, 7))
    traj = q0[:, None] + np.linspace(0, 1, 32)[None, :, None] * rng.uniform(-0.5, 0.5, (batch, 1, 7))
    batch_d = {"depth": np.repeat(view.depth[None], batch, 0), "K": np.repeat(view.K[None], batch, 0),
               "T_base_cam": np.repeat(view.T_base_cam[None], batch, 0), "start_q": traj[:, 0],
               "goal_pose": robot.ee_pose(traj[:, -1]), "trajectory": traj, "graph_planner": np.zeros(batch, bool)}
    return robot, trainer, view, batch_d


@bench("diffusion_sample_12x5")
def diffusion_sample_12x5():
    """Encode one 256² view + 5 DDIM steps for 12 samples (the planner's sampling phase); baseline: 1 sample."""
    from diffusion.seeder import Seeder

    robot, trainer, view, b = _setup(1)
    seeder = Seeder(trainer.ema, trainer.norm, trainer.schedule, trainer.device, robot)
    start, goal = b["start_q"][0], b["goal_pose"][0]
    med, _ = median_time(lambda: seeder.sample(view, start, goal, n=12, steps=5), n=20)
    one, _ = median_time(lambda: seeder.sample(view, start, goal, n=1, steps=5), n=20)
    return {"median_s": med, "n": 20, "baseline": one, "ratio": med / one, "samples": 12, "steps": 5}


@bench("diffusion_train_step")
def diffusion_train_step():
    """One AdamW step of the default model on a batch of 32 (augmentation, FK loss, EMA included)."""
    _, trainer, _, b = _setup(32)
    rng = np.random.default_rng(0)
    med, _ = median_time(lambda: trainer.train_step(b, rng), n=10)
    return {"median_s": med, "n": 10, "batch": 32, "steps_per_30min": int(1800 / med)}
