"""The training loss: squared distance between robot link points under the true and the predicted noise.

Reading of the paper's loss: a noise ``eps`` at step t implies a clean trajectory
``x0 = (x_t - sqrt(1 - ab_t) eps) / sqrt(ab_t)``. The true noise implies the data ``x0``, the predicted
noise the model's ``x0_hat``; both are mapped through FK of points on the links and compared in metres,
so errors in joints that move much of the robot cost more. The network outputs ``x0_hat`` directly and
its noise prediction is derived from it (:meth:`Schedule.eps_from_x0`): with an eps-output network the
reconstruction amplifies errors by ``1 / sqrt(ab_t)`` (x300 at t = K-1), FK saturates on such angles and
the model did not learn the noisy steps at all (measured: samples 2 rad off a single training trajectory).
A joint-space term ``joint_weight * |x0_hat - x0|^2`` (normalised joints) is added: FK alone is
many-to-one and non-convex in q, and the FK-only loss stalled in a wrong configuration (measured on one
trajectory, 300 steps: samples 0.51 rad off with FK only, 0.004 rad with joint_weight = 1).
Samples are weighted ``1 + alpha * graph_planner``.
"""

from __future__ import annotations

import torch

from diffusion.kinematics import LinkPointsFK
from diffusion.normalise import Normalisation


class FKLoss(torch.nn.Module):
    """``forward(x0, x0_hat (B, T, 7) normalised joints, weight (B,)) -> (loss (), per_sample (B,))``.

    ``per_sample`` is the mean squared point distance [m^2] over waypoints and points, plus ``joint_weight``
    times the mean squared error of the normalised joints, before ``weight``.
    """

    def __init__(self, fk: LinkPointsFK, norm: Normalisation, joint_weight: float = 1.0):
        super().__init__()
        self.fk = fk
        self.joint_weight = float(joint_weight)
        self.register_buffer("lower", torch.tensor(norm.lower, dtype=torch.float32))
        self.register_buffer("upper", torch.tensor(norm.upper, dtype=torch.float32))

    def joints(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised joints ``(..., 7)`` -> radians ``(..., 7)``."""
        return self.lower + (x + 1) * 0.5 * (self.upper - self.lower)

    def forward(self, x0: torch.Tensor, x0_hat: torch.Tensor,
                weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x0.shape != x0_hat.shape or x0.dim() != 3 or x0.shape[-1] != 7:
            raise ValueError(f"expected x0 and x0_hat of one shape (B, T, 7), got {tuple(x0.shape)}, "
                             f"{tuple(x0_hat.shape)}")
        d = self.fk(self.joints(x0_hat)) - self.fk(self.joints(x0))  # (B, T, M, 3)
        per_sample = d.square().sum(-1).mean((1, 2)) + self.joint_weight * (x0_hat - x0).square().mean((1, 2))
        return (per_sample * weight).mean(), per_sample.detach()
