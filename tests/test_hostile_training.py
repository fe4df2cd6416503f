"""A killed short training keeps its work (issue #16): SIGTERM/SIGINT (to the process or its whole group)
and wall time write a checkpoint that resumes, though ``checkpoint_every`` is never reached."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from interrupts import ctrl_c_during_step
from test_diffusion_pipeline import CFG

import pipelines.train
from datagen.robot.model import default_robot
from diffusion.checkpoint import load_checkpoint
from pipelines.train import train

torch.set_num_threads(1)
LONG = dataclasses.replace(CFG, steps=10**6, checkpoint_every=10**6, val_every=10**6)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The training in a child process; it touches ``marker`` once 3 steps are done (an observer of
# Trainer.train_step, not a change to it), so the test signals it mid-run without guessing a sleep.
CHILD = """
import json, pathlib, sys
import torch
import diffusion.trainer
from diffusion.config import TrainConfig
from pipelines.train import train

torch.set_num_threads(1)
store, out, marker, cfg = sys.argv[1:]
step = diffusion.trainer.Trainer.train_step

def observed(self, batch, rng):
    loss = step(self, batch, rng)
    if self.step == 3:
        pathlib.Path(marker).touch()
    return loss

diffusion.trainer.Trainer.train_step = observed
train(store, out, TrainConfig.from_dict(json.loads(cfg)), device="cpu", progress=False)
"""


def test_a_terminated_training_checkpoints_and_resumes(training_store, tmp_path):
    signum = signal.SIGTERM
    out, marker = str(tmp_path / "m.pt"), tmp_path / "steps_begun"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, training_store, out, str(marker), json.dumps(LONG.to_dict())],
                            cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert marker.exists(), proc.communicate()[0] if proc.poll() is not None else "no step in 120 s"
    proc.send_signal(signum)
    output = proc.communicate(timeout=120)[0]
    assert proc.returncode != 0  # the signal still ends the process
    assert f"{signal.Signals(signum).name} at step" in output, output
    ck = load_checkpoint(out, default_robot().urdf_hash, map_location="cpu")
    step = ck["state"]["step"]
    assert step >= 3 and len(ck["history"]["loss"]) == step
    logs = []
    history = train(training_store, out, dataclasses.replace(LONG, steps=step + 2), device="cpu", progress=False,
                    log=logs.append)
    assert logs[0] == f"resuming {out} at step {step} of {step + 2}" and history["step"] == step + 2


def test_a_sigterm_to_the_whole_process_group_checkpoints(training_store, tmp_path):
    """``timeout``, ``kill -- -PGID`` and batch schedulers signal the whole group, the loader worker too: the
    worker must not die of it (the trainer would fail waiting for its batch, or while writing the checkpoint)."""
    out, marker = str(tmp_path / "m.pt"), tmp_path / "steps_begun"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, training_store, out, str(marker), json.dumps(LONG.to_dict())],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # its own group, as a shell job's
    deadline = time.monotonic() + 120
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert marker.exists(), proc.communicate()[0] if proc.poll() is not None else "no step in 120 s"
    os.killpg(proc.pid, signal.SIGTERM)
    output = proc.communicate(timeout=120)[0]
    assert proc.returncode == -signal.SIGTERM and "SIGTERM at step" in output, output
    assert load_checkpoint(out, default_robot().urdf_hash, map_location="cpu")["state"]["step"] >= 3
    assert sorted(os.listdir(tmp_path)) == ["m.pt", "m_loss.png", "steps_begun"]  # no half-written temp file


def test_wall_time_checkpoints_between_checkpoint_every(training_store, tmp_path, monkeypatch):
    saves = []
    real = pipelines.train.save_checkpoint
    monkeypatch.setattr(pipelines.train, "save_checkpoint", lambda path, payload: saves.append(
        payload["state"]["step"]) or real(path, payload))
    monkeypatch.setattr(pipelines.train, "CHECKPOINT_SECONDS", 0.0)  # every step is "minutes later"
    train(training_store, str(tmp_path / "m.pt"), dataclasses.replace(LONG, steps=3), device="cpu", progress=False,
          log=lambda _: None)
    assert saves[:3] == [1, 2, 3]


def test_ctrl_c_checkpoints_then_interrupts(training_store, tmp_path, monkeypatch):
    with ctrl_c_during_step(monkeypatch, 3):
        out, logs = str(tmp_path / "m.pt"), []
        with pytest.raises(KeyboardInterrupt):
            train(training_store, out, LONG, device="cpu", progress=False, log=logs.append)
        assert logs[-1] == f"SIGINT at step 3: checkpoint {out} (run again to resume)"
        assert load_checkpoint(out, default_robot().urdf_hash, map_location="cpu")["state"]["step"] == 3
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the caller's handler is back
