"""`seeder-data train --nproc 2`: two gloo ranks under DistributedDataParallel on the CPU train a checkpoint
in the one-process format that the planner loads, share a stop signal sent to their parent and rank 0's
plateau verdicts, and a run resumed with another layout says where its data restarts."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import torch
from test_diffusion_pipeline import CFG
from typer.testing import CliRunner

from benchmark.protocol import Query, as_plan
from datagen.robot.model import default_robot
from datagen.store.dataset import open_dataset
from diffusion.checkpoint import load_checkpoint
from diffusion.data import LoaderPosition
from diffusion.trainer import Trainer
from pipelines.cli import app
from pipelines.train import train

torch.set_num_threads(1)
ROBOT = default_robot()
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHORT = dataclasses.replace(CFG, steps=4, val_every=2, checkpoint_every=2)


def test_two_processes_write_the_one_process_format(training_store, tmp_path):
    out = str(tmp_path / "m.pt")
    history = train(training_store, out, SHORT, device="cpu", progress=False, nproc=2, workers=1)
    assert history["step"] == 4 and len(history["loss"]) == 4 and np.all(np.isfinite(history["loss"]))
    assert history["val_step"] == [2, 4] and np.all(np.isfinite(history["val_loss"]))
    ck = load_checkpoint(out, ROBOT.urdf_hash, map_location="cpu")
    single = Trainer(SHORT, ROBOT, "cpu").state()
    for part in ("net", "ema"):
        assert ck["state"][part].keys() == single[part].keys()  # no DDP "module." prefixes
    assert ck["state"]["loader"] == LoaderPosition(0, 0, 2, 1, SHORT.batch // 2).to_dict()
    from benchmark.planners.diffusion import diffusion_only

    ds = open_dataset(training_store)
    p = ds.problem(1)
    q = Query(problem=1, start_q=p.start_q, goal_pose=p.goal_pose, robot=ROBOT, views=tuple(ds.views_of(1)),
              scene=None, seed=0)
    plan = as_plan(diffusion_only(checkpoint=out, device="cpu").plan(q))
    assert plan.waypoints.shape == (32, 7) and np.all(np.isfinite(plan.waypoints))
    # one process resumes it; the stream of two ranks cannot be continued by one, so the data restarts
    logs = []
    more = train(training_store, out, dataclasses.replace(SHORT, steps=5), device="cpu", progress=False,
                 log=logs.append, workers=0)
    assert more["step"] == 5 and logs[0] == (f"resuming {out} at step 4 of 5 (loader layout changed (world_size "
                                             f"2 -> 1, workers 1 -> 0, batch 4 -> 8): the data restarts at epoch 9)")


def test_rank_0s_plateau_verdicts_reach_the_other_rank(training_store, tmp_path):
    """Rank 0 alone validates: the learning-rate drop at step 4 and the stop at step 6 must reach rank 1 too
    (a rank left training would wait forever in the next all-reduce, and the run fail after the grace)."""
    out = str(tmp_path / "m.pt")
    forced = dataclasses.replace(CFG, steps=100, warmup=1, val_every=2, checkpoint_every=100, patience=1,
                                 plateau_tol=0.99, lr_drops=1)  # no evaluation after the first improves
    history = train(training_store, out, forced, device="cpu", progress=False, nproc=2, workers=0)
    assert history["step"] == 6 and history["val_step"] == [2, 4, 6]
    assert history["training"]["stopped"] == "plateau" and history["training"]["lr_drop_steps"] == [4]
    ck = load_checkpoint(out, ROBOT.urdf_hash, map_location="cpu")
    assert ck["state"]["opt"]["param_groups"][0]["lr"] == forced.lr * forced.lr_drop
    assert ck["state"]["best"]["step"] == 2


def test_layouts_that_cannot_run_are_one_line_errors(training_store, tmp_path):
    runner = CliRunner()
    for args, message in [(["--nproc", "3"], "batch 8 is not a multiple of the 3 processes"),
                          (["--nproc", "0"], "--nproc must be >= 1"),
                          (["--nproc", "2", "--loader-workers", "3"], "4 samples, fewer than the 2 process(es) x 3"),
                          (["--loader-workers", "-1"], "loader workers must be >= 0")]:
        cfg = tmp_path / "c.yaml"
        cfg.write_text(json.dumps(CFG.to_dict()))  # JSON is YAML
        res = runner.invoke(app, ["train", "--dataset", training_store, "--out", str(tmp_path / "m.pt"),
                                  "--config", str(cfg), "--device", "cpu", *args])
        lines = res.output.strip().splitlines()
        assert res.exit_code == 1 and len(lines) == 1 and message in lines[0], res.output


PARENT = """
import json, sys
import torch
from diffusion.config import TrainConfig
from pipelines.train import train

torch.set_num_threads(1)
store, out, cfg = sys.argv[1:]
train(store, out, TrainConfig.from_dict(json.loads(cfg)), device="cpu", progress=False, nproc=2)
"""


def test_a_signal_to_the_parent_stops_both_ranks_at_one_checkpoint(training_store, tmp_path):
    long = dataclasses.replace(CFG, steps=10**6, checkpoint_every=2, val_every=10**6)
    out = tmp_path / "m.pt"
    proc = subprocess.Popen([sys.executable, "-c", PARENT, training_store, str(out), json.dumps(long.to_dict())],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 240
    while not out.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert out.exists(), proc.communicate()[0] if proc.poll() is not None else "no checkpoint in 240 s"
    proc.send_signal(signal.SIGTERM)
    output = proc.communicate(timeout=180)[0]
    assert proc.returncode == -signal.SIGTERM, output  # the parent ends by the signal, after its ranks
    assert output.count("SIGTERM at step") == 1, output  # rank 0 reports, once
    ck = load_checkpoint(str(out), ROBOT.urdf_hash, map_location="cpu")
    step = ck["state"]["step"]
    assert step >= 2 and len(ck["history"]["loss"]) == step and f"SIGTERM at step {step}:" in output
