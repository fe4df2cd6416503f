"""The packed sampling path (diffusion/inference.py, Seeder.sample's default) against the module-by-module path
it replaced: the same network outputs and the same samples, for the same weights, noise and seed."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.robot.transforms import make_transform, rotation_about
from datagen.world.types import View
from diffusion.config import ModelConfig
from diffusion.inference import mish, packed
from diffusion.model import SeederNet
from diffusion.normalise import Normalisation
from diffusion.schedule import Schedule
from diffusion.seeder import Seeder

torch.set_num_threads(1)
VIEW = View(depth=np.random.default_rng(0).uniform(0.6, 1.6, (64, 64)).astype(np.float32),
            K=np.array([[60.0, 0, 31.5], [0, 60.0, 31.5], [0, 0, 1]]),
            T_base_cam=make_transform(rotation_about("x", np.pi), np.array([0.5, 0.0, 1.4])))


def random_net(cfg: ModelConfig = ModelConfig(), seed: int = 0) -> SeederNet:
    """A network whose every parameter is random (the default init leaves GroupNorm at 1 / 0, which would hide a
    mix-up of its scale and shift)."""
    torch.manual_seed(seed)
    net = SeederNet(cfg).eval().requires_grad_(False)
    for m in net.modules():
        if isinstance(m, torch.nn.GroupNorm):
            m.weight.normal_(1.0, 0.3)
            m.bias.normal_(0.0, 0.3)
    return net


@pytest.fixture(scope="module")
def robot():
    return default_robot()


@pytest.mark.parametrize("cfg", [ModelConfig(),
                                 ModelConfig(unet_channels=(16, 24, 32, 40), kernel=3, groups=4, step_dim=32)],
                         ids=["default", "four-levels-kernel-3"])
@pytest.mark.parametrize("batch", [1, 12])
def test_packed_unet_equals_the_module(cfg, batch):
    net = random_net(cfg)
    cond = torch.randn(1, cfg.vit_dim + cfg.problem_dim)
    x = torch.randn(batch, 32, 7)
    with torch.inference_mode():
        unet = packed(net.unet)
        films = unet.film([99, 59, 0], cond)
        for t, film in zip([99, 59, 0], films, strict=True):
            ref = net(x, torch.full((batch,), t), cond.expand(batch, -1))
            torch.testing.assert_close(unet(x, film), ref, rtol=1e-5, atol=2e-5)
        with pytest.raises(ValueError, match="divisible by"):
            unet(torch.randn(batch, 30, 7), films[0])


def test_mish_matches_torch_and_survives_overflow():
    x = torch.cat([torch.linspace(-40, 40, 20001), torch.tensor([-1e4, 88.0, 89.0, 1e4, 3e38])])
    out = mish(x)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out, F.mish(x), rtol=2e-6, atol=1e-6)


def test_packed_weights_follow_updates():
    net = random_net()
    a = packed(net.unet)
    assert packed(net.unet) is a  # cached
    with torch.no_grad():
        net.unet.out[1].bias.add_(1.0)  # an EMA-style in-place update
    b = packed(net.unet)
    assert b is not a
    net.load_state_dict(random_net(seed=1).state_dict())
    c = packed(net.unet)
    assert c is not b
    x, cond = torch.randn(3, 32, 7), torch.randn(1, 160)
    with torch.inference_mode():
        torch.testing.assert_close(c(x, c.film([19], cond)[0]), net(x, torch.full((3,), 19), cond.expand(3, -1)),
                                   rtol=1e-5, atol=2e-5)


def test_sample_x0_is_the_eps_sampler():
    """In float64 (no rounding to amplify), the x0 sampler is :meth:`Schedule.sample` exactly."""
    s = Schedule(100)

    def x0_model(x, t):
        return torch.tanh(x) * (0.5 + 0.004 * t)

    def eps_fn(x, tt):
        return s.eps_from_x0(x, tt, x0_model(x, int(tt[0])))

    def pin(x0):
        x0 = x0.clamp(-0.9, 0.9)
        x0[:, 0] = 0.25
        return x0

    x_T = torch.randn((4, 32, 7), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    for steps, eta in ((5, 0.0), (5, 0.7), (1, 0.0), (100, 1.0)):
        a = s.sample(eps_fn, x_T, steps, eta, torch.Generator().manual_seed(1), pin)
        b = s.sample_x0(x0_model, x_T, steps, eta, torch.Generator().manual_seed(1), pin)
        torch.testing.assert_close(b, a, rtol=0, atol=1e-9)


@pytest.mark.parametrize("kw", [{}, {"eta": 0.5}, {"n": 1}, {"n": 5, "steps": 10}, {"goal_q": "two"}],
                         ids=["ddim", "eta", "one-sample", "ten-steps", "inpainted"])
def test_seeder_packed_samples_equal_the_module_path(robot, kw):
    seeder = Seeder(random_net(), Normalisation.for_robot(robot), Schedule(100), torch.device("cpu"), robot)
    start = NEUTRAL_Q.copy()
    goal = robot.ee_pose(NEUTRAL_Q + 0.4)
    if kw.get("goal_q") == "two":
        kw = {"goal_q": np.stack([NEUTRAL_Q + 0.4, NEUTRAL_Q - 0.3])}
    a = seeder.sample(VIEW, start, goal, rng=np.random.default_rng(7), packed=False, **kw)
    b = seeder.sample(VIEW, start, goal, rng=np.random.default_rng(7), **kw)
    assert b.shape == a.shape == (kw.get("n", 12), 32, 7)
    # the module path takes each estimate through its noise and back (x 1/sqrt(alpha_bar) ~ 300 at t = 99): that
    # path's float32 rounding, not a difference in what is computed, sets the tolerance
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-4)
    np.testing.assert_array_equal(b[:, 0], np.broadcast_to(start, (len(b), 7)))


def test_one_step_is_the_projected_estimate(robot):
    """With one DDIM step the sample is the network's clipped, pinned estimate from x_T: nothing else."""
    net = random_net()
    norm = Normalisation.for_robot(robot)
    seeder = Seeder(net, norm, Schedule(100), torch.device("cpu"), robot)
    start, goal = NEUTRAL_Q.copy(), robot.ee_pose(NEUTRAL_Q + 0.4)
    rng = np.random.default_rng(3)
    out = seeder.sample(VIEW, start, goal, n=4, steps=1, rng=rng)
    from diffusion.model import model_inputs

    gen = torch.Generator().manual_seed(int(np.random.default_rng(3).integers(2**63)))
    x_T = torch.randn((4, 32, 7), generator=gen)
    with torch.no_grad():
        cond = net.encode(**model_inputs(norm, net.cfg, VIEW.depth[None], VIEW.K[None], VIEW.T_base_cam[None],
                                         start[None], goal[None]))
        x0 = net(x_T, torch.full((4,), 99), cond.expand(4, -1)).clamp(-1, 1)
    want = np.clip(norm.q_inv(x0.double().numpy()), robot.limits.lower, robot.limits.upper)
    want[:, 0] = start
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-5)
