"""CUDA path of the diffusion seeder: train a few steps (bf16 autocast, TrainConfig.bf16) and sample on the
GPU, print timings, and check a checkpoint written on CUDA, and its model export, load on the CPU with the
same samples.

Run: .venv/bin/python scripts/cuda_check.py [--paper]   (exits 2 when no CUDA device is present)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time

import numpy as np
import torch

from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.world.types import View
from diffusion.checkpoint import export_model, save_checkpoint
from diffusion.config import PAPER_MODEL, TrainConfig
from diffusion.seeder import Seeder
from diffusion.trainer import Trainer
from render.cameras import intrinsics, look_at


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paper", action="store_true", help="the paper's model size instead of the CPU default")
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args()
    if not torch.cuda.is_available():
        print("no CUDA device", file=sys.stderr)
        return 2
    robot = default_robot()
    cfg = TrainConfig(batch=32)
    if args.paper:
        cfg = dataclasses.replace(cfg, model=PAPER_MODEL)
    trainer = Trainer(cfg, robot, "cuda")
    rng = np.random.default_rng(0)
    view = View(depth=rng.uniform(0.5, 2.0, (256, 256)).astype(np.float32), K=intrinsics(256),
                T_base_cam=look_at(np.array([1.6, 0.0, 1.0]), np.array([0.5, 0.0, 0.3])))
    B = cfg.batch
    q0 = NEUTRAL_Q + rng.uniform(-0.5, 0.5, (B, 7))
    traj = q0[:, None] + np.linspace(0, 1, 32)[None, :, None] * rng.uniform(-0.5, 0.5, (B, 1, 7))
    batch = {"depth": np.repeat(view.depth[None], B, 0), "K": np.repeat(view.K[None], B, 0),
             "T_base_cam": np.repeat(view.T_base_cam[None], B, 0), "start_q": traj[:, 0],
             "goal_pose": robot.ee_pose(traj[:, -1]), "trajectory": traj, "graph_planner": np.zeros(B, bool)}
    trainer.train_step(batch, rng)  # warm-up (cuDNN autotune, allocator)
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    losses = [trainer.train_step(batch, rng) for _ in range(args.steps)]
    torch.cuda.synchronize()
    step_s = (time.perf_counter() - t0) / args.steps
    print(f"{torch.cuda.get_device_name()}: train step (batch {B}, autocast {trainer.amp or 'off'}) "
          f"{step_s * 1000:.1f} ms, loss {losses[0]:.3e} -> {losses[-1]:.3e}")
    gpu = Seeder(trainer.ema, trainer.norm, trainer.schedule, trainer.device, robot)
    gpu.sample(view, traj[0, 0], batch["goal_pose"][0])
    times = []
    for _ in range(20):
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        a = gpu.sample(view, traj[0, 0], batch["goal_pose"][0], n=12, steps=5, rng=np.random.default_rng(1))
        torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    print(f"sample 12 x 5 DDIM steps: median {np.median(times) * 1000:.1f} ms")
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "cuda.pt")
        save_checkpoint(path, trainer.payload("cuda-check", {"loss": losses, "val_step": [], "val_loss": []}))
        export_model(path, os.path.join(d, "cuda.model.pt"), robot.urdf_hash)
        diffs = {}
        for name in ("cuda.pt", "cuda.model.pt"):
            cpu = Seeder.load(os.path.join(d, name), device="cpu")
            b = cpu.sample(view, traj[0, 0], batch["goal_pose"][0], n=12, steps=5, rng=np.random.default_rng(1))
            diffs[name] = np.abs(a - b).max()
            print(f"{name} on CPU: max |q_cuda - q_cpu| = {diffs[name]:.2e} rad")
    return 0 if max(diffs.values()) < 1e-3 and np.isfinite(losses).all() else 1


if __name__ == "__main__":
    sys.exit(main())
