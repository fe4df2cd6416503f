"""Inference: load a trained seeder and draw trajectory samples for one problem from one depth view."""

from __future__ import annotations

import numpy as np
import torch

from datagen.robot.model import Robot, default_robot
from datagen.world.types import View
from diffusion.checkpoint import CheckpointError, load_model
from diffusion.config import model_from_dict
from diffusion.inference import packed as packed_unet
from diffusion.model import SeederNet, model_inputs
from diffusion.normalise import Normalisation
from diffusion.schedule import Schedule


class Seeder:
    """A trained seeder (EMA weights) on ``device``; :meth:`sample` is the planners' entry point."""

    def __init__(self, net: SeederNet, norm: Normalisation, schedule: Schedule, device: torch.device,
                 robot: Robot):
        self.net = net.eval().requires_grad_(False)
        packed_unet(self.net.unet)  # now, not in the first query's time (again only if the weights change)
        self.norm = norm
        self.schedule = schedule
        self.device = device
        self.robot = robot

    @staticmethod
    def load(path: str, device: str | None = None, robot: Robot | None = None, threads: int = 1) -> Seeder:
        """Load a training checkpoint or a model export (``seeder-data export-model``) on ``device``
        (default CUDA when present, else CPU with ``threads`` torch threads)."""
        robot = robot or default_robot()
        dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        if dev.type == "cpu":
            torch.set_num_threads(threads)
        m = load_model(path, robot.urdf_hash, map_location=dev)
        try:
            cfg = model_from_dict(m["model_config"])
            norm = Normalisation.from_dict(m["normalisation"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{path}: its model config does not read ({type(e).__name__}: {e})") from None
        net = SeederNet(cfg)
        try:
            net.load_state_dict(m["weights"])
        except (RuntimeError, TypeError, AttributeError) as e:
            raise CheckpointError(f"{path}: weights do not match its model config: {str(e).splitlines()[0]}") from None
        return Seeder(net.to(dev), norm, Schedule(cfg.diffusion_steps), dev, robot)

    def sample(self, view: View, start_q: np.ndarray, goal_pose: np.ndarray, n: int = 12, steps: int = 5,
               rng: np.random.Generator | None = None, eta: float = 0.0,
               goal_q: np.ndarray | None = None, packed: bool = True) -> np.ndarray:
        """``n`` trajectories ``(n, 32, 7)`` [rad] for one problem, from one encoding pass.

        Each DDIM step's clean estimate is clipped to the joint limits and its first waypoint pinned to
        ``start_q (7,)``; ``goal_pose (7,)`` is xyz + wxyz of ``panda_hand``. With ``goal_q (G, 7)`` the
        last waypoint is pinned too (inpainting), sample i to ``goal_q[i % G]``: the model then only
        shapes the path between two known ends.

        ``packed`` (the default): under ``torch.inference_mode``, the UNet runs with its weights packed for matrix
        products and each step's FiLM computed once for all samples (:mod:`diffusion.inference`), the clean
        estimate taken as it is (:meth:`Schedule.sample_x0`). ``packed=False`` is the module-by-module path
        (``SeederNet.forward`` through :meth:`Schedule.sample`, as before the packed path; the reference it is
        tested against): the same samples to float rounding.
        """
        start_q = np.asarray(start_q, dtype=np.float64)
        goal_pose = np.asarray(goal_pose, dtype=np.float64)
        if start_q.shape != (7,) or goal_pose.shape != (7,):
            raise ValueError(f"expected start_q (7,) and goal_pose (7,), got {start_q.shape}, {goal_pose.shape}")
        if n < 1:
            raise ValueError(f"number of samples must be >= 1, got {n}")
        rng = rng if rng is not None else np.random.default_rng(0)
        if goal_q is not None:
            goal_q = np.asarray(goal_q, dtype=np.float64).reshape(-1, 7)
            if len(goal_q) == 0:
                raise ValueError("goal_q must hold at least one configuration (G, 7)")
            goal_q = goal_q[np.arange(n) % len(goal_q)]  # (n, 7): sample i ends at solution i mod G
        with torch.inference_mode() if packed else torch.no_grad():
            x = self._sample(view, start_q, goal_pose, n, steps, rng, eta, goal_q, packed)
        q = np.clip(self.norm.q_inv(x.cpu().double().numpy()), self.robot.limits.lower, self.robot.limits.upper)
        q[:, 0] = start_q  # exactly (the normalised copy went through float32)
        if goal_q is not None:
            q[:, -1] = goal_q
        return q

    def _sample(self, view: View, start_q: np.ndarray, goal_pose: np.ndarray, n: int, steps: int,
                rng: np.random.Generator, eta: float, goal_q: np.ndarray | None, packed: bool) -> torch.Tensor:
        """:meth:`sample` in normalised joints, ``(n, 32, 7)``; ``goal_q (n, 7)`` or None."""
        ts = self.schedule.timesteps(steps)  # a bad step count fails before any work
        inputs = model_inputs(self.norm, self.net.cfg, view.depth[None], view.K[None], view.T_base_cam[None],
                              start_q[None], goal_pose[None], self.device)
        cond = self.net.encode(**inputs)  # (1, D): one encoding pass, shared by the samples and the steps
        start = torch.from_numpy(self.norm.q(start_q)).to(self.device)
        ends = None
        if goal_q is not None:
            ends = torch.from_numpy(self.norm.q(goal_q)).to(self.device, torch.float32)

        def project(x0):
            x0 = x0.clamp(-1.0, 1.0)
            x0[:, 0] = start
            if ends is not None:
                x0[:, -1] = ends
            return x0

        gen = torch.Generator().manual_seed(int(rng.integers(2**63)))
        x_T = torch.randn((n, 32, 7), generator=gen).to(self.device)
        if packed:
            unet = packed_unet(self.net.unet)
            films = dict(zip(ts[:-1], unet.film(ts[:-1], cond), strict=True))
            return self.schedule.sample_x0(lambda x, t: unet(x, films[t]), x_T, steps, eta=eta, generator=gen,
                                           project_x0=project)
        cond = cond.expand(n, -1)

        def eps_fn(x, t):
            return self.schedule.eps_from_x0(x, t, self.net(x, t, cond))

        return self.schedule.sample(eps_fn, x_T, steps, eta=eta, generator=gen, project_x0=project)
