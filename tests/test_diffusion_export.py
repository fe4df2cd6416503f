"""The inference export (`seeder-data export-model`): EMA weights, model config and normalisation only, read
weights-only, loaded by the planners like a checkpoint and refused where only a checkpoint will do."""

import numpy as np
import pytest
import torch
from test_diffusion_train import TINY, VIEW, handful
from typer.testing import CliRunner

from datagen.robot.model import default_robot
from diffusion.checkpoint import CheckpointError, export_model, load_checkpoint, save_checkpoint
from diffusion.config import TrainConfig
from diffusion.seeder import Seeder
from diffusion.trainer import Trainer
from pipelines.cli import app

ROBOT = default_robot()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    trainer = Trainer(TrainConfig(model=TINY, steps=2, batch=4, points_per_link=2), ROBOT, "cpu")
    trainer.train_step(handful(ROBOT), np.random.default_rng(0))
    trainer.train_step(handful(ROBOT), np.random.default_rng(1))
    path = str(tmp_path_factory.mktemp("export") / "m.pt")
    save_checkpoint(path, trainer.payload("abc", {"loss": [1.0, 0.5], "val_step": [], "val_loss": []}))
    return path


def sample(path):
    b = handful(ROBOT)
    return Seeder.load(path, device="cpu").sample(VIEW, b["start_q"][1], b["goal_pose"][1], n=3,
                                                  rng=np.random.default_rng(4))


def test_the_export_samples_as_the_checkpoint_does_and_holds_no_training_state(checkpoint, tmp_path):
    out = str(tmp_path / "m.model.pt")
    export_model(checkpoint, out, ROBOT.urdf_hash)
    np.testing.assert_array_equal(sample(out), sample(checkpoint))
    held = torch.load(out, weights_only=True)
    assert set(held) == {"format", "format_version", "package_version", "model_config", "normalisation",
                         "dataset_hash", "urdf_hash", "weights"}
    full = torch.load(checkpoint, weights_only=True)
    assert held["weights"].keys() == full["state"]["ema"].keys()
    for k, v in held["weights"].items():
        torch.testing.assert_close(v, full["state"]["ema"][k], rtol=0, atol=0)
    from benchmark.planners.diffusion import diffusion

    assert diffusion(checkpoint=out, device="cpu").seeder.net.cfg == TINY
    with pytest.raises(CheckpointError, match="is a model export .*cannot be resumed.*--overwrite"):
        load_checkpoint(out, ROBOT.urdf_hash)


def test_an_export_is_checked_as_a_checkpoint_is(checkpoint, tmp_path):
    out = str(tmp_path / "m.model.pt")
    export_model(checkpoint, out, ROBOT.urdf_hash)
    held = torch.load(out, weights_only=True)
    for change, message in [({"urdf_hash": "0" * 64}, "trained for another robot"),
                            ({"format_version": 7}, "has model export format 7, this package reads 1"),
                            ({"weights": {"bogus": torch.zeros(1)}}, "weights do not match its model config"),
                            ({"model_config": {**held["model_config"], "vit_dim": "wide"}},
                             "its model config does not read")]:
        torch.save({**held, **change}, out)
        with pytest.raises(CheckpointError, match=message):
            Seeder.load(out, device="cpu")
    torch.save({k: v for k, v in held.items() if k != "normalisation"}, out)
    with pytest.raises(CheckpointError, match="it lacks normalisation"):
        Seeder.load(out, device="cpu")


def test_export_model_command(checkpoint, tmp_path):
    runner = CliRunner()
    out = str(tmp_path / "e.pt")
    res = runner.invoke(app, ["export-model", "--checkpoint", checkpoint, "--out", out])
    assert res.exit_code == 0 and res.output.startswith(f"wrote {out} ("), res.output
    res = runner.invoke(app, ["export-model", "--checkpoint", checkpoint, "--out", out])
    assert res.exit_code == 1 and "exists; pass --overwrite" in res.output
    assert runner.invoke(app, ["export-model", "--checkpoint", checkpoint, "--out", out, "--overwrite"]).exit_code == 0
    for args, message in [(["--checkpoint", checkpoint, "--out", checkpoint], "is the checkpoint itself"),
                          (["--checkpoint", str(tmp_path / "none.pt")], "checkpoint not found"),
                          (["--checkpoint", out, "--out", str(tmp_path / "again.pt")], None)]:
        res = runner.invoke(app, ["export-model", *args])
        if message is None:  # an export of an export holds the same: allowed
            assert res.exit_code == 0, res.output
            continue
        lines = res.output.strip().splitlines()
        assert res.exit_code == 1 and len(lines) == 1 and message in lines[0], res.output
