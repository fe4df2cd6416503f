"""The noise schedule: DDPM forward process for training (K steps) and the DDIM sampler for inference.

Timesteps are ``t = 0 .. K-1``; ``alpha_bar[t] = prod_{s<=t} (1 - beta_s)``; ``x_t = sqrt(alpha_bar_t) x0 +
sqrt(1 - alpha_bar_t) eps``. The network outputs the clean estimate; the sampler
works with the noise it implies (:meth:`Schedule.eps_from_x0`). DDIM (Song et al. 2021) visits ``steps`` timesteps
spaced "trailing" (``K-1, ..., K/steps - 1``, then the clean sample), so it starts from pure noise; with
``steps = K`` and ``eta = 1`` it is DDPM's ancestral sampler exactly, with ``eta = 0`` it is deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x_t (B, ...), t (B,) long) -> eps (B, ...)
X0Fn = Callable[[torch.Tensor, int], torch.Tensor]  # (x_t (B, ...), t shared by the batch) -> x0_hat (B, ...)


class Schedule:
    """Squared-cosine ("cap v2") beta schedule over ``K`` steps, as Diffusion Policy uses for K = 100."""

    def __init__(self, K: int = 100, max_beta: float = 0.999):
        if K < 1:
            raise ValueError(f"number of diffusion steps must be >= 1, got {K}")
        self.K = K

        def f(s):
            return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2

        betas = [min(1 - f((i + 1) / K) / f(i / K), max_beta) for i in range(K)]
        self.betas = torch.tensor(betas, dtype=torch.float64)
        self.alpha_bar = torch.cumprod(1 - self.betas, dim=0)

    def _ab(self, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """``alpha_bar`` at ``t (B,)`` (``-1`` = clean, 1.0) shaped to broadcast against ``like (B, ...)``."""
        ab = torch.where(t >= 0, self.alpha_bar.to(t.device)[t.clamp(min=0)], torch.ones((), dtype=torch.float64,
                                                                                         device=t.device))
        return ab.to(like.dtype).reshape((-1,) + (1,) * (like.dim() - 1))

    def add_noise(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Forward process: ``x0, noise (B, ...)``, ``t (B,)`` -> ``x_t (B, ...)``."""
        ab = self._ab(t, x0)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def x0_from_eps(self, x_t: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """The clean sample that ``eps`` implies: ``(x_t - sqrt(1 - ab) eps) / sqrt(ab)``."""
        ab = self._ab(t, x_t)
        return (x_t - (1 - ab).sqrt() * eps) / ab.sqrt()

    def eps_from_x0(self, x_t: torch.Tensor, t: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        """The noise that a clean estimate implies: ``(x_t - sqrt(ab) x0) / sqrt(1 - ab)`` (``t >= 0``)."""
        ab = self._ab(t, x_t)
        return (x_t - ab.sqrt() * x0) / (1 - ab).sqrt()

    def timesteps(self, steps: int) -> list[int]:
        """The DDIM visiting order for ``steps`` steps, ending at -1 (the clean sample)."""
        if not 1 <= steps <= self.K:
            raise ValueError(f"denoising steps must be in [1, {self.K}], got {steps}")
        return [round(self.K - i * self.K / steps) - 1 for i in range(steps)] + [-1]

    @torch.no_grad()
    def sample(self, eps_fn: EpsFn, x_T: torch.Tensor, steps: int, eta: float = 0.0,
               generator: torch.Generator | None = None,
               project_x0: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
        """DDIM from ``x_T (B, ...)`` (unit Gaussian) to a clean sample ``(B, ...)``.

        ``generator`` (a CPU generator) draws the injected noise when ``eta > 0``.
        ``project_x0`` constrains each step's clean-sample estimate (e.g. clip to [-1, 1], pin the start);
        the noise direction is recomputed from the projected estimate so both stay consistent.
        """
        x = x_T
        ts = self.timesteps(steps)
        for t, t_prev in zip(ts[:-1], ts[1:], strict=True):
            tt = torch.full((x.shape[0],), t, dtype=torch.long, device=x.device)
            tp = torch.full_like(tt, t_prev)
            ab, ab_prev = self._ab(tt, x), self._ab(tp, x)
            x0 = self.x0_from_eps(x, tt, eps_fn(x, tt))
            if project_x0 is not None:
                x0 = project_x0(x0)
            eps = self.eps_from_x0(x, tt, x0)
            sigma = eta * ((1 - ab_prev) / (1 - ab) * (1 - ab / ab_prev)).sqrt()
            x = ab_prev.sqrt() * x0 + (1 - ab_prev - sigma**2).clamp(min=0).sqrt() * eps
            if eta > 0 and t_prev >= 0:
                x = x + sigma * torch.randn(x.shape, generator=generator, dtype=x.dtype).to(x.device)
        return x

    def sample_x0(self, x0_fn: X0Fn, x_T: torch.Tensor, steps: int, eta: float = 0.0,
                  generator: torch.Generator | None = None,
                  project_x0: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
        """:meth:`sample` for a network that outputs the clean estimate, every sample at the same step: ``x0_fn(x_t,
        t)`` with ``t`` an int. The estimate is used as it is (:meth:`sample` would take it through the noise it
        implies and back, which multiplies float32 rounding by up to ``sqrt((1 - ab) / ab)``, ~300 at t = 99), and
        the step's coefficients are Python floats from the float64 table; the noise (``eta > 0``) is drawn as
        :meth:`sample` draws it. Autograd is the caller's: sample under ``torch.inference_mode``."""
        x = x_T
        ts = self.timesteps(steps)
        ab_of = self.alpha_bar.tolist()
        for t, t_prev in zip(ts[:-1], ts[1:], strict=True):
            ab, ab_prev = ab_of[t], (ab_of[t_prev] if t_prev >= 0 else 1.0)
            x0 = x0_fn(x, t)
            if project_x0 is not None:
                x0 = project_x0(x0)
            sigma = eta * math.sqrt((1 - ab_prev) / (1 - ab) * (1 - ab / ab_prev))
            c_eps = math.sqrt(max(1 - ab_prev - sigma**2, 0.0))
            # x_prev = sqrt(ab_prev) x0 + c_eps eps, eps = (x - sqrt(ab) x0) / sqrt(1 - ab)
            k = c_eps / math.sqrt(1 - ab)
            x = torch.add(x0 * (math.sqrt(ab_prev) - k * math.sqrt(ab)), x, alpha=k)
            if eta > 0 and t_prev >= 0:
                x = x + sigma * torch.randn(x.shape, generator=generator, dtype=x.dtype).to(x.device)
        return x
