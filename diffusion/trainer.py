"""One training step of the seeder — augmentation, noise, FK loss, AdamW, EMA — and its state.

The dataset-facing loop (loader, validation schedule, checkpoints, progress) is ``pipelines/train.py``.
Batches are dicts of numpy arrays: ``depth (B, H, W)``, ``K (B, 3, 3)``, ``T_base_cam (B, 4, 4)``,
``start_q (B, 7)``, ``goal_pose (B, 7)``, ``trajectory (B, 32, 7)`` [rad], ``graph_planner (B,)`` bool.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from datagen.robot import Robot
from diffusion.config import TrainConfig
from diffusion.kinematics import LinkPointsFK, link_surface_points
from diffusion.loss import FKLoss
from diffusion.model import SeederNet, model_inputs
from diffusion.normalise import Normalisation
from diffusion.schedule import Schedule

BATCH_KEYS = ("depth", "K", "T_base_cam", "start_q", "goal_pose", "trajectory", "graph_planner")


def reverse_problems(batch: dict, robot: Robot, flip: np.ndarray) -> dict:
    """Swap start and goal where ``flip (B,)`` is True: the trajectory runs backwards, the new start is its
    old last waypoint and the new goal pose is FK of the old start. Returns a new dict."""
    flip = np.asarray(flip, bool)
    out = dict(batch)
    traj = np.asarray(batch["trajectory"], dtype=np.float64)
    out["trajectory"] = np.where(flip[:, None, None], traj[:, ::-1], traj)
    out["start_q"] = np.where(flip[:, None], traj[:, -1], batch["start_q"])
    if flip.any():
        goal = np.array(batch["goal_pose"], dtype=np.float64)
        goal[flip] = robot.ee_pose(traj[flip, 0])
        out["goal_pose"] = goal
    return out


def device_default() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class Trainer:
    """Model, EMA copy, AdamW, learning-rate schedule and FK loss for one run of ``cfg``."""

    def __init__(self, cfg: TrainConfig, robot: Robot, device: torch.device | str | None = None):
        self.cfg = cfg
        self.robot = robot
        self.device = torch.device(device) if device is not None else device_default()
        if self.device.type == "cpu":
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.norm = Normalisation.for_robot(robot)
        self.schedule = Schedule(cfg.model.diffusion_steps)
        self.net = SeederNet(cfg.model).to(self.device)
        self.ema = copy.deepcopy(self.net).requires_grad_(False)
        # The link points are part of the loss definition: fixed by a constant seed, not the run's.
        link, pts = link_surface_points(robot, cfg.points_per_link, np.random.default_rng(0))
        self.loss = FKLoss(LinkPointsFK(robot, link, pts), self.norm, cfg.joint_weight).to(self.device)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.lr_sched = torch.optim.lr_scheduler.LambdaLR(self.opt, self._lr_factor)
        self.step = 0

    def _lr_factor(self, step: int) -> float:
        if step < self.cfg.warmup:
            return (step + 1) / self.cfg.warmup
        frac = min(1.0, (step - self.cfg.warmup) / max(1, self.cfg.steps - self.cfg.warmup))
        return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * frac))

    def _losses(self, net: SeederNet, batch: dict, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        missing = [k for k in BATCH_KEYS if k not in batch]
        if missing:
            raise KeyError(f"training batch lacks {missing}")
        x0 = torch.from_numpy(self.norm.q(batch["trajectory"])).to(self.device)
        if x0.dim() != 3 or x0.shape[1:] != (32, 7):
            raise ValueError(f"expected trajectories (B, 32, 7), got {tuple(x0.shape)}")
        B = x0.shape[0]
        cond = net.encode(**model_inputs(self.norm, self.cfg.model, batch["depth"], batch["K"],
                                         batch["T_base_cam"], batch["start_q"], batch["goal_pose"], self.device))
        t = torch.randint(0, self.schedule.K, (B,), generator=gen, device="cpu").to(self.device)
        noise = torch.randn(x0.shape, generator=gen, device="cpu").to(self.device)
        x_t = self.schedule.add_noise(x0, t, noise)
        x0_hat = net(x_t, t, cond)
        weight = 1.0 + self.cfg.alpha * torch.as_tensor(np.asarray(batch["graph_planner"], np.float32),
                                                        device=self.device)
        return self.loss(x0, x0_hat, weight)

    def train_step(self, batch: dict, rng: np.random.Generator) -> float:
        """Augment (reverse with probability ``reverse_p``), one AdamW step, EMA update; returns the loss."""
        flip = rng.random(len(batch["trajectory"])) < self.cfg.reverse_p
        batch = reverse_problems(batch, self.robot, flip)
        gen = torch.Generator().manual_seed(int(rng.integers(2**63)))
        self.net.train()
        loss, _ = self._losses(self.net, batch, gen)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 1.0)
        self.opt.step()
        self.lr_sched.step()
        self.step += 1
        # EMA with warm-up, so early checkpoints are not dominated by the random initialisation
        decay = min(self.cfg.ema_decay, (1 + self.step) / (10 + self.step))
        with torch.no_grad():
            for pe, p in zip(self.ema.parameters(), self.net.parameters(), strict=True):
                pe.lerp_(p, 1 - decay)
            for be, b in zip(self.ema.buffers(), self.net.buffers(), strict=True):
                be.copy_(b)
        return float(loss.detach())

    @torch.no_grad()
    def eval_loss(self, batches: list[dict], seed: int = 0) -> float:
        """Mean loss of the EMA model over ``batches`` with fixed noise (so values compare across steps)."""
        gen = torch.Generator().manual_seed(seed)
        self.ema.eval()
        total, n = 0.0, 0
        for b in batches:
            loss, _ = self._losses(self.ema, b, gen)
            total += float(loss) * len(b["trajectory"])
            n += len(b["trajectory"])
        return total / max(n, 1)

    def payload(self, dataset_hash: str, history: dict) -> dict:
        """Everything a checkpoint holds (see :mod:`diffusion.checkpoint`)."""
        return {"train_config": self.cfg.to_dict(), "normalisation": self.norm.to_dict(),
                "dataset_hash": dataset_hash, "urdf_hash": self.robot.urdf_hash, "state": self.state(),
                "history": history}

    def state(self) -> dict:
        return {"net": self.net.state_dict(), "ema": self.ema.state_dict(), "opt": self.opt.state_dict(),
                "lr_sched": self.lr_sched.state_dict(), "step": self.step}

    def load_state(self, s: dict) -> None:
        self.net.load_state_dict(s["net"])
        self.ema.load_state_dict(s["ema"])
        self.opt.load_state_dict(s["opt"])
        self.lr_sched.load_state_dict(s["lr_sched"])
        self.step = int(s["step"])
