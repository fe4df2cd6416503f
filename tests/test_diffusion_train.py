"""Training mechanics of the seeder: reversal augmentation, overfitting a handful of trajectories, and
checkpoints that reload identically on CPU and refuse what does not match."""

import dataclasses

import numpy as np
import pytest
import torch

from datagen.robot.model import default_robot
from datagen.robot.transforms import make_transform, rotation_about
from datagen.world.types import View
from diffusion.checkpoint import CheckpointError, save_checkpoint
from diffusion.config import ModelConfig, TrainConfig
from diffusion.seeder import Seeder
from diffusion.trainer import Trainer, reverse_problems

torch.set_num_threads(1)
TINY = ModelConfig(image_size=16, patch=8, vit_dim=32, vit_layers=1, vit_heads=2, problem_dim=32,
                   unet_channels=(16, 32, 64), step_dim=32)
VIEW = View(depth=np.full((32, 32), 1.0, np.float32), K=np.array([[30.0, 0, 15.5], [0, 30.0, 15.5], [0, 0, 1]]),
            T_base_cam=make_transform(rotation_about("x", np.pi), np.array([0.5, 0.0, 1.4])))


def handful(robot, n=4, seed=0):
    """``n`` curved joint-space trajectories between random mid-range configurations, as a batch dict."""
    rng = np.random.default_rng(seed)
    mid, span = (robot.limits.lower + robot.limits.upper) / 2, (robot.limits.upper - robot.limits.lower)
    q0 = mid + rng.uniform(-0.3, 0.3, (n, 7)) * span
    q1 = mid + rng.uniform(-0.3, 0.3, (n, 7)) * span
    s = np.linspace(0, 1, 32)[None, :, None]
    smooth = s * s * (3 - 2 * s)
    bump = np.sin(np.pi * s) * rng.uniform(-0.4, 0.4, (n, 1, 7))
    traj = q0[:, None] + (q1 - q0)[:, None] * smooth + bump
    return {"depth": np.repeat(VIEW.depth[None], n, 0), "K": np.repeat(VIEW.K[None], n, 0),
            "T_base_cam": np.repeat(VIEW.T_base_cam[None], n, 0), "start_q": traj[:, 0],
            "goal_pose": robot.ee_pose(traj[:, -1]), "trajectory": traj.astype(np.float32),
            "graph_planner": np.arange(n) % 2 == 0}


def test_reverse_problems_swaps_start_and_goal():
    robot = default_robot()
    b = handful(robot)
    flip = np.array([True, False, True, False])
    r = reverse_problems(b, robot, flip)
    np.testing.assert_array_equal(r["trajectory"][0], b["trajectory"][0][::-1])
    np.testing.assert_array_equal(r["trajectory"][1], b["trajectory"][1])
    np.testing.assert_allclose(r["start_q"][0], b["trajectory"][0, -1])
    np.testing.assert_allclose(r["goal_pose"][2], robot.ee_pose(b["trajectory"][2, 0].astype(float)), atol=1e-12)
    np.testing.assert_array_equal(r["goal_pose"][1], b["goal_pose"][1])
    assert b["trajectory"][0, 0, 0] != r["trajectory"][0, 0, 0]  # the input batch is not modified


def test_tiny_model_overfits_a_handful_of_trajectories():
    robot = default_robot()
    cfg = TrainConfig(model=TINY, steps=300, batch=8, lr=3e-3, warmup=20, ema_decay=0.9, reverse_p=0.0,
                      points_per_link=2)
    trainer = Trainer(cfg, robot, "cpu")
    data = handful(robot)
    batch = {k: np.concatenate([v] * 2) for k, v in data.items()}
    rng = np.random.default_rng(0)
    losses = [trainer.train_step(batch, rng) for _ in range(cfg.steps)]
    assert np.mean(losses[-50:]) < 0.05 * np.mean(losses[:10])
    seeder = Seeder(trainer.ema, trainer.norm, trainer.schedule, trainer.device, robot)
    for i in range(4):
        samples = seeder.sample(VIEW, data["start_q"][i], data["goal_pose"][i], n=4, steps=5,
                                rng=np.random.default_rng(i))
        err = np.abs(samples - data["trajectory"][i]).mean(axis=(1, 2))  # mean |dq| per sample [rad]
        others = [np.abs(samples - data["trajectory"][j]).mean(axis=(1, 2)) for j in range(4) if j != i]
        assert np.all(err < 0.1), f"problem {i}: samples {err} rad from their trajectory"
        assert np.all(err < np.min(others, axis=0))
        np.testing.assert_array_equal(samples[:, 0], np.tile(data["start_q"][i], (4, 1)))  # pinned start


def test_checkpoint_round_trip_and_refusals(tmp_path):
    robot = default_robot()
    cfg = TrainConfig(model=TINY, steps=2, batch=4, points_per_link=2)
    trainer = Trainer(cfg, robot, "cpu")
    trainer.train_step(handful(robot), np.random.default_rng(0))
    path = str(tmp_path / "m.pt")
    save_checkpoint(path, trainer.payload("abc", {"loss": [], "val_step": [], "val_loss": []}))
    seeder = Seeder.load(path, device="cpu")
    a = seeder.sample(VIEW, handful(robot)["start_q"][0], handful(robot)["goal_pose"][0], n=3,
                      rng=np.random.default_rng(5))
    b = Seeder(trainer.ema, trainer.norm, trainer.schedule, trainer.device, robot).sample(
        VIEW, handful(robot)["start_q"][0], handful(robot)["goal_pose"][0], n=3, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (3, 32, 7) and robot.limits.within(a).all()

    with pytest.raises(CheckpointError, match="checkpoint not found: .*nope.pt"):
        Seeder.load(str(tmp_path / "nope.pt"))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="is not a seeder checkpoint"):
        Seeder.load(str(tmp_path / "junk.pt"))
    (tmp_path / "cut.pt").write_bytes(open(path, "rb").read()[:1000])
    with pytest.raises(CheckpointError, match="is not readable"):
        Seeder.load(str(tmp_path / "cut.pt"))
    payload = trainer.payload("abc", {})
    for change, message in [({"urdf_hash": "0" * 64}, "trained for another robot"),
                            ({"package_version": "9.9.0"}, "written by seeder 9.9.0"),
                            ({"train_config": dataclasses.replace(cfg, model=dataclasses.replace(
                                TINY, vit_dim=64)).to_dict()}, "weights do not match its model config")]:
        bad = str(tmp_path / "bad.pt")
        save_checkpoint(bad, payload)
        ck = torch.load(bad, weights_only=True)
        ck.update(change)
        torch.save(ck, bad)
        with pytest.raises(CheckpointError, match=message):
            Seeder.load(bad, device="cpu")
