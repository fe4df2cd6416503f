"""Checkpoint files a user hands over (`--planner-arg checkpoint=F`, `seeder-data train --out F`) are read
weights-only: a pickle whose unpickling would run code is refused and nothing in it runs; a checkpoint
we trained still loads by both paths."""

import dataclasses

import numpy as np
import pytest
import torch
from test_dataset import make_columns, write
from test_diffusion_train import TINY, VIEW, handful
from typer.testing import CliRunner

from datagen.robot.model import default_robot
from datagen.store.fingerprint import dataset_hash
from diffusion.checkpoint import CheckpointError, save_checkpoint
from diffusion.config import TrainConfig
from diffusion.seeder import Seeder
from diffusion.trainer import Trainer
from pipelines.cli import app
from pipelines.train import _resume_state, train

torch.set_num_threads(1)
ROBOT = default_robot()
CFG = TrainConfig(model=TINY, steps=2, batch=4, points_per_link=2)


class Payload:
    """Unpickled with ``weights_only=False``, this writes ``marker``: any code could run instead."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').write('ran')",)


def _trained(path):
    trainer = Trainer(CFG, ROBOT, "cpu")
    trainer.train_step(handful(ROBOT), np.random.default_rng(0))
    save_checkpoint(str(path), trainer.payload("abc", {"loss": [1.0], "val_step": [], "val_loss": []}))


def test_a_checkpoint_that_would_run_code_is_refused_unrun(tmp_path):
    marker = tmp_path / "marker"
    evil = tmp_path / "evil.pt"
    _trained(evil)
    ck = torch.load(evil, weights_only=True)
    torch.save({**ck, "history": Payload(marker)}, evil)  # a real checkpoint with one object more
    for load in (lambda: Seeder.load(str(evil), device="cpu"),
                 lambda: _resume_state(str(evil), CFG, "abc", ROBOT, overwrite=False)):
        with pytest.raises(CheckpointError, match="is not a seeder checkpoint: it holds more than tensors"):
            load()
    # the training command's resume path: one line, no traceback, nothing run
    data = str(tmp_path / "d.zarr")
    write(data, make_columns(np.random.default_rng(0))[0])
    res = CliRunner().invoke(app, ["train", "--dataset", data, "--out", str(evil), "--steps", "1", "--device", "cpu"])
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and "is not a seeder checkpoint" in lines[0], res.output
    assert not marker.exists()
    # weights-only, of this dataset and config, but a state that is not what we write: refused too
    garbled = tmp_path / "garbled.pt"
    torch.save({**ck, "dataset_hash": dataset_hash(data),
                "state": {**ck["state"], "net": {"bogus": torch.zeros(1)}}}, garbled)
    with pytest.raises(CheckpointError, match="its training state does not load"):
        train(data, str(garbled), CFG, device="cpu", progress=False)


def test_a_trained_checkpoint_loads_weights_only_by_both_paths(tmp_path):
    path = tmp_path / "m.pt"
    _trained(path)
    seeder = Seeder.load(str(path), device="cpu")
    batch = handful(ROBOT)
    assert seeder.sample(VIEW, batch["start_q"][0], batch["goal_pose"][0], n=2,
                         rng=np.random.default_rng(0)).shape == (2, 32, 7)
    ck = _resume_state(str(path), CFG, "abc", ROBOT, overwrite=False)
    resumed = Trainer(CFG, ROBOT, "cpu")
    resumed.load_state(ck["state"])  # optimizer and scheduler state included
    assert resumed.step == 1 and ck["history"]["loss"] == [1.0]
    with pytest.raises(CheckpointError, match="different config"):
        _resume_state(str(path), dataclasses.replace(CFG, lr=1.0), "abc", ROBOT, overwrite=False)
