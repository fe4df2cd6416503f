"""Resume state: a run stopped and resumed on the same layout ends bit-identical to an uninterrupted one (the
loader position and per-step randomness are in the checkpoint); a checkpoint from before the loader position
existed still resumes; the bf16 autocast path trains."""

import dataclasses
import hashlib
import json

import numpy as np
import torch
import zarr
from test_diffusion_pipeline import CFG
from test_diffusion_train import handful

from datagen.robot.model import default_robot
from datagen.store.fingerprint import dataset_hash
from diffusion.checkpoint import load_checkpoint
from diffusion.trainer import Trainer
from pipelines.train import train

torch.set_num_threads(1)
ROBOT = default_robot()
# warm-up longer than the run: the learning rate then does not depend on `steps`, which a resume may grow
RUN = dataclasses.replace(CFG, steps=6, warmup=100, val_every=3, checkpoint_every=3)


def state(path):
    return load_checkpoint(path, ROBOT.urdf_hash, map_location="cpu")["state"]


def test_stop_and_resume_equals_one_run(training_store, tmp_path):
    straight, resumed = str(tmp_path / "a.pt"), str(tmp_path / "b.pt")
    train(training_store, straight, RUN, device="cpu", progress=False, log=lambda _: None, workers=1)
    train(training_store, resumed, dataclasses.replace(RUN, steps=3), device="cpu", progress=False, log=lambda _: None,
          workers=1)
    logs = []
    train(training_store, resumed, RUN, device="cpu", progress=False, log=logs.append, workers=1)
    assert logs[0] == f"resuming {resumed} at step 3 of 6"  # no note: the saved stream continues
    a, b = state(straight), state(resumed)
    for part in ("net", "ema"):
        for k, v in a[part].items():
            torch.testing.assert_close(b[part][k], v, rtol=0, atol=0, msg=f"{part}.{k}")
    for k, v in a["opt"]["state"][0].items():
        torch.testing.assert_close(b["opt"]["state"][0][k], v, rtol=0, atol=0)
    assert a["step"] == b["step"] == 6 and a["loader"] == b["loader"]


def test_a_checkpoint_without_loader_position_resumes(training_store, tmp_path):
    out = str(tmp_path / "old.pt")
    train(training_store, out, dataclasses.replace(RUN, steps=2), device="cpu", progress=False, log=lambda _: None,
          workers=0)
    ck = torch.load(out, weights_only=True)
    del ck["state"]["loader"]  # as written before the loader position was saved
    torch.save(ck, out)
    logs = []
    history = train(training_store, out, dataclasses.replace(RUN, steps=3), device="cpu", progress=False,
                    log=logs.append, workers=0)
    assert history["step"] == 3
    assert logs[0] == (f"resuming {out} at step 2 of 3 (the checkpoint has no loader position: the data "
                       f"restarts at epoch 0)")


def test_a_checkpoint_with_the_old_dataset_hash_resumes(training_store, tmp_path):
    """Checkpoints recorded the hash of the store's root attributes alone before the store had one fingerprint
    (datagen.store.fingerprint): such a checkpoint resumes on its dataset, and is saved on with the new hash."""
    out = str(tmp_path / "old.pt")
    train(training_store, out, dataclasses.replace(RUN, steps=2), device="cpu", progress=False, log=lambda _: None,
          workers=0)
    ck = torch.load(out, weights_only=True)
    attrs = dict(zarr.open_group(training_store, mode="r").attrs)
    old = hashlib.sha256(json.dumps(attrs, sort_keys=True, default=str).encode()).hexdigest()[:16]
    assert old != ck["dataset_hash"]
    torch.save({**ck, "dataset_hash": old}, out)  # as written before
    history = train(training_store, out, dataclasses.replace(RUN, steps=3), device="cpu", progress=False,
                    log=lambda _: None, workers=0)
    assert history["step"] == 3
    assert load_checkpoint(out, ROBOT.urdf_hash, map_location="cpu")["dataset_hash"] == dataset_hash(training_store)


def test_bf16_autocast_runs_the_network_in_bf16_and_the_loss_in_float32():
    cfg = dataclasses.replace(CFG, steps=2, reverse_p=0.0)
    batch = handful(ROBOT)
    seen, losses = {}, {}
    for name, amp in (("fp32", None), ("bf16", torch.bfloat16)):
        trainer = Trainer(cfg, ROBOT, "cpu")
        trainer.amp = amp  # CUDA's setting, on the CPU's autocast
        hook = trainer.net.unet.register_forward_hook(lambda m, i, o, name=name: seen.__setitem__(name, o.dtype))
        before = {k: v.clone() for k, v in trainer.net.state_dict().items()}
        losses[name] = trainer.train_step(batch, np.random.default_rng(0))
        hook.remove()
        assert any(not torch.equal(before[k], v) for k, v in trainer.net.state_dict().items())
    assert seen == {"fp32": torch.float32, "bf16": torch.bfloat16}
    assert np.isfinite(losses["bf16"]) and abs(losses["bf16"] - losses["fp32"]) < 0.05 * losses["fp32"]
    assert Trainer(cfg, ROBOT, "cpu").amp is None  # on the CPU a run trains in float32
