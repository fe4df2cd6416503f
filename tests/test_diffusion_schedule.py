"""The DDPM schedule and the DDIM sampler against an independent DDPM ancestral sampler."""

import pytest
import torch

from diffusion.schedule import Schedule

torch.set_num_threads(1)


def eps_model(x, t):
    """A fixed, nonlinear stand-in for a trained network (any function will do for sampler identities)."""
    return 0.5 * torch.tanh(x) + 0.01 * t.double()[:, None, None] * torch.sin(3 * x)


def ddpm_ancestral(s: Schedule, x, gen):
    """DDPM (Ho et al. 2020, eq. 6-7): x_{t-1} ~ N(mu_tilde(x_t, x0_hat), beta_tilde_t), written from the paper."""
    for t in range(s.K - 1, -1, -1):
        tt = torch.full((x.shape[0],), t, dtype=torch.long)
        ab = s.alpha_bar[t]
        ab_prev = s.alpha_bar[t - 1] if t > 0 else torch.tensor(1.0, dtype=torch.float64)
        beta = s.betas[t]
        x0 = (x - (1 - ab).sqrt() * eps_model(x, tt)) / ab.sqrt()
        mean = ab_prev.sqrt() * beta / (1 - ab) * x0 + (1 - beta).sqrt() * (1 - ab_prev) / (1 - ab) * x
        var = (1 - ab_prev) / (1 - ab) * beta
        x = mean
        if t > 0:
            x = x + var.sqrt() * torch.randn(x.shape, generator=gen, dtype=x.dtype)
    return x


def test_timesteps_are_trailing_and_end_clean():
    s = Schedule(100)
    assert s.timesteps(5) == [99, 79, 59, 39, 19, -1]
    assert s.timesteps(100) == list(range(99, -1, -1)) + [-1]
    with pytest.raises(ValueError, match=r"denoising steps must be in \[1, 100\]"):
        s.timesteps(0)


def test_schedule_endpoints_and_noise_inverse():
    s = Schedule(100)
    assert s.alpha_bar[0] > 0.999 and s.alpha_bar[-1] < 1e-4  # clean at t=0, (almost) pure noise at K-1
    assert torch.all(s.alpha_bar[1:] < s.alpha_bar[:-1])
    x0 = torch.randn(4, 32, 7, dtype=torch.float64)
    eps = torch.randn_like(x0)
    t = torch.tensor([0, 10, 50, 98])
    np_x = s.add_noise(x0, t, eps)
    torch.testing.assert_close(s.x0_from_eps(np_x, t, eps), x0)
    torch.testing.assert_close(s.eps_from_x0(np_x, t, x0), eps)


def test_ddim_with_all_steps_and_eta_one_is_ddpm():
    """With steps = K and eta = 1, DDIM's sigma_t equals DDPM's posterior std and its mean equals DDPM's
    posterior mean, so given the same noise draws the two samplers produce the same samples."""
    s = Schedule(100)
    x_T = torch.randn(3, 32, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    ref = ddpm_ancestral(s, x_T.clone(), torch.Generator().manual_seed(2))
    out = s.sample(eps_model, x_T.clone(), steps=100, eta=1.0, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(out, ref, rtol=1e-9, atol=1e-9)


def test_ddim_eta_zero_is_deterministic_and_exact_for_an_oracle():
    """For data concentrated on one point x*, the ideal eps-predictor is (x_t - sqrt(ab) x*) / sqrt(1 - ab);
    the deterministic (eta = 0) DDIM then lands on x* from any start, with 5 steps as with all K."""
    s = Schedule(100)
    x_star = torch.linspace(-0.9, 0.9, 32 * 7, dtype=torch.float64).reshape(1, 32, 7)

    def oracle(x, t):
        ab = s.alpha_bar[t].reshape(-1, 1, 1)
        return (x - ab.sqrt() * x_star) / (1 - ab).sqrt()

    x_T = torch.randn(4, 32, 7, dtype=torch.float64)
    for steps in (5, 100):
        torch.testing.assert_close(s.sample(oracle, x_T, steps), x_star.expand(4, -1, -1))
    a = s.sample(eps_model, x_T, 5)
    torch.testing.assert_close(s.sample(eps_model, x_T, 5), a, rtol=0, atol=0)


def test_projection_applies_to_every_estimate():
    s = Schedule(100)
    x_T = torch.randn(2, 32, 7, dtype=torch.float64)

    def pin(x0):
        x0 = x0.clamp(-1, 1)
        x0[:, 0] = 0.25
        return x0

    out = s.sample(eps_model, x_T, 5, project_x0=pin)
    assert torch.all(out[:, 0] == 0.25) and out.abs().max() <= 1.0
