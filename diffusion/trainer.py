"""One training step of the seeder — augmentation, noise, FK loss, AdamW, EMA — and its state.

The dataset-facing loop (loader, validation schedule, checkpoints, progress) is ``pipelines/train.py``.
Batches are dicts of numpy arrays: a view, raw (``depth (B, H, W)``, ``K (B, 3, 3)``, ``T_base_cam (B, 4, 4)``)
or decoded by the loader (``points``, ``valid``, ``camera``: :func:`diffusion.model.view_inputs`), and
``start_q (B, 7)``, ``goal_pose (B, 7)``, ``trajectory (B, 32, 7)`` [rad], ``graph_planner (B,)`` bool.

Several processes: :meth:`Trainer.distribute` wraps the network in DistributedDataParallel (gradients
averaged over the ranks' batches); the state it saves is the bare network's, the same as one process's.
On CUDA (with bf16 support) the forward pass runs under bf16 autocast (``TrainConfig.bf16``); the loss is float32.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from datagen.robot.model import Robot
from diffusion.config import TrainConfig
from diffusion.kinematics import LinkPointsFK, link_surface_points
from diffusion.loss import FKLoss
from diffusion.model import SeederNet, decoded, encoder_inputs
from diffusion.normalise import Normalisation
from diffusion.schedule import Schedule

BATCH_KEYS = ("start_q", "goal_pose", "trajectory", "graph_planner")  # and a view, raw or decoded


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


def step_memory(cfg: TrainConfig, height: int, width: int, world: int = 1, streams: int = 1) -> tuple[int, int]:
    """A lower bound of what one training step of ``cfg`` holds at once on views of ``height x width`` pixels,
    summed over ``world`` processes of ``streams`` loader streams each: ``(data, activations)`` bytes.

    ``data``: the shuffle buffers' raw samples (float32 depth) and, per process, the batch the trainer holds
    with the two a loader prefetches per stream, each as raw samples, stacked, and back-projected at full
    resolution before subsampling (3 float32 a pixel). ``activations``: what the forward pass keeps for the
    backward one, counted low — the ViT's token maps (4 of ``vit_dim`` a layer) and attention matrices, the
    UNet's feature maps (4 a level, down and up) at float32. Meant for refusing a config that cannot run
    (``batch: 100000000``), not for sizing one."""
    m = cfg.model
    raw = 4 * height * width + 4 * (32 * 7 + 7 + 7 + 16 + 9 + 4)  # one sample as the loader yields it
    decoded = 3 * 4 * height * width + (3 * 4 + 1) * m.image_size ** 2
    batch = cfg.batch  # the global batch: batch / world per process, world processes
    in_flight = batch * (1 + 2 * streams)  # the trainer's batch and those the loader prefetches
    data = cfg.shuffle_buffer * streams * world * raw + in_flight * (2 * raw + decoded)
    tokens = (m.image_size // m.patch) ** 2
    vit = m.vit_layers * (4 * tokens * m.vit_dim + m.vit_heads * tokens * tokens) * 4
    unet = 2 * 4 * 32 * sum(m.unet_channels) * 4
    return int(data), int(batch * (vit + unet))


class TrainingPass(torch.nn.Module):
    """Encoder and UNet in one ``forward``, so DistributedDataParallel sees the whole pass of ``net``
    (it syncs gradients only for work done inside its forward). Holds no parameters of its own."""

    def __init__(self, net: SeederNet):
        super().__init__()
        self.net = net

    def forward(self, inputs: dict, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.net(x_t, t, self.net.encode(**inputs))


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
        self.horizon = cfg.steps  # the last step, where the cosine decay ends (the epoch count may set it lower)
        self.lr_scale = 1.0  # the plateau stop's drops so far (lr_drop ** drops)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.lr_sched = torch.optim.lr_scheduler.LambdaLR(self.opt, self._lr_factor)
        self.step = 0
        self.best: dict | None = None  # {step, val_loss, ema}: the EMA weights of the lowest val loss so far
        self.model: torch.nn.Module = TrainingPass(self.net)  # what train_step runs (DDP-wrapped by distribute)
        self.ema_model = TrainingPass(self.ema)
        cuda_bf16 = self.device.type == "cuda" and torch.cuda.is_bf16_supported()
        self.amp = torch.bfloat16 if cfg.bf16 and cuda_bf16 else None  # autocast dtype of the forward pass

    def distribute(self) -> None:
        """Train under DistributedDataParallel in the initialised default process group (call after
        :meth:`load_state`: DDP starts every rank from rank 0's weights)."""
        from torch.nn.parallel import DistributedDataParallel

        ids = [self.device.index if self.device.index is not None else torch.cuda.current_device()] \
            if self.device.type == "cuda" else None
        self.model = DistributedDataParallel(TrainingPass(self.net), device_ids=ids)

    def _lr_factor(self, step: int) -> float:
        """The learning rate of ``step`` over ``cfg.lr``: linear warm-up, then ``lr_scale`` with a plateau
        stop (no end is known in advance) or a cosine decay to 10 % at ``horizon`` without one."""
        if step < self.cfg.warmup:
            return (step + 1) / self.cfg.warmup * self.lr_scale
        if self.cfg.patience:
            return self.lr_scale
        frac = min(1.0, (step - self.cfg.warmup) / max(1, self.horizon - self.cfg.warmup))
        return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * frac))

    def set_lr_scale(self, scale: float) -> None:
        """Scale the learning rate from the next step on (a plateau's drop); the optimizer state saved after
        this holds the new rate, so a run resumed from it continues with it."""
        self.lr_scale = scale
        lrs = [base * self._lr_factor(self.lr_sched.last_epoch) for base in self.lr_sched.base_lrs]
        for group, lr in zip(self.opt.param_groups, lrs, strict=True):
            group["lr"] = lr
        self.lr_sched._last_lr = lrs  # what get_last_lr reports, as LambdaLR.step sets it

    def keep_best(self, val_loss: float) -> None:
        """Hold a CPU copy of the EMA weights now as the best, with their step and ``val_loss``."""
        self.best = {"step": self.step, "val_loss": float(val_loss),
                     "ema": {k: v.detach().to("cpu", copy=True) for k, v in self.ema.state_dict().items()}}

    def _losses(self, model: torch.nn.Module, batch: dict, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        missing = [k for k in BATCH_KEYS if k not in batch]
        if missing:
            raise KeyError(f"training batch lacks {missing}")
        x0 = torch.from_numpy(self.norm.q(batch["trajectory"])).to(self.device)
        if x0.dim() != 3 or x0.shape[1:] != (32, 7):
            raise ValueError(f"expected trajectories (B, 32, 7), got {tuple(x0.shape)}")
        B = x0.shape[0]
        inputs = encoder_inputs(self.norm, decoded(self.norm, self.cfg.model, batch), batch["start_q"],
                                batch["goal_pose"], self.device)
        t = torch.randint(0, self.schedule.K, (B,), generator=gen, device="cpu").to(self.device)
        noise = torch.randn(x0.shape, generator=gen, device="cpu").to(self.device)
        x_t = self.schedule.add_noise(x0, t, noise)
        with torch.autocast(self.device.type, dtype=self.amp or torch.float32, enabled=self.amp is not None):
            x0_hat = model(inputs, x_t, t)
        weight = 1.0 + self.cfg.alpha * torch.as_tensor(np.asarray(batch["graph_planner"], np.float32),
                                                        device=self.device)
        return self.loss(x0, x0_hat.float(), weight)

    def train_step(self, batch: dict, rng: np.random.Generator) -> float:
        """Augment (reverse with probability ``reverse_p``), one AdamW step, EMA update; returns the loss."""
        flip = rng.random(len(batch["trajectory"])) < self.cfg.reverse_p
        batch = reverse_problems(batch, self.robot, flip)
        gen = torch.Generator().manual_seed(int(rng.integers(2**63)))
        self.model.train()
        loss, _ = self._losses(self.model, batch, gen)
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
            loss, _ = self._losses(self.ema_model, b, gen)
            total += float(loss) * len(b["trajectory"])
            n += len(b["trajectory"])
        return total / max(n, 1)

    def payload(self, dataset_hash: str, history: dict, loader: dict | None = None,
                training: dict | None = None) -> dict:
        """Everything a checkpoint holds (see :mod:`diffusion.checkpoint`); ``loader`` is the loader position
        (:class:`diffusion.data.LoaderPosition` as a dict), left out when there is none, and ``training`` the
        run's summary (steps, epochs, best val loss, why it stopped), left out when None."""
        state = self.state() if loader is None else {**self.state(), "loader": loader}
        extra = {} if training is None else {"training": training}
        return {"train_config": self.cfg.to_dict(), "normalisation": self.norm.to_dict(),
                "dataset_hash": dataset_hash, "urdf_hash": self.robot.urdf_hash, "state": state,
                "history": history, **extra}

    def state(self) -> dict:
        """Weights of the bare network (no DDP ``module.`` prefix), EMA, optimizer, schedule and step, and the
        best EMA weights (:meth:`keep_best`) when there are any."""
        best = {} if self.best is None else {"best": self.best}
        return {"net": self.net.state_dict(), "ema": self.ema.state_dict(), "opt": self.opt.state_dict(),
                "lr_sched": self.lr_sched.state_dict(), "step": self.step, **best}

    def load_state(self, s: dict) -> None:
        self.net.load_state_dict(s["net"])
        self.ema.load_state_dict(s["ema"])
        self.opt.load_state_dict(s["opt"])
        self.lr_sched.load_state_dict(s["lr_sched"])
        self.step = int(s["step"])
        best = s.get("best")
        if best is not None:
            mine = self.ema.state_dict()
            if best["ema"].keys() != mine.keys() or any(best["ema"][k].shape != v.shape for k, v in mine.items()):
                raise ValueError("its best EMA weights do not fit the model")
            self.best = {"step": int(best["step"]), "val_loss": float(best["val_loss"]), "ema": best["ema"]}
