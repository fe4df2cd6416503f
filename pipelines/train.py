"""The training stage: the seeder on a dataset's train split, validated on its val split.

Resumable: a checkpoint is written every ``checkpoint_every`` steps, every ``CHECKPOINT_SECONDS`` of wall
time, on SIGINT/SIGTERM (after the step in progress; the signal then takes its usual course) and at the end
(atomically), so a killed run loses minutes, not the run; and a
run pointed at an existing checkpoint continues from it if it was made by the same config on the same
dataset (``steps`` may grow); anything else is refused unless ``overwrite``. After a resume the data
order differs from an uninterrupted run (the loader's generator is keyed by the resume step), so a
resumed model is equivalent, not bit-identical. A loss-curve PNG is written beside the checkpoint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np

from datagen.dataset import open_dataset
from datagen.loader import ShardLoader, collate
from datagen.robot import Robot, default_robot
from diffusion.checkpoint import (
    CheckpointError,
    dataset_hash,
    load_checkpoint,
    save_checkpoint,
)
from diffusion.config import TrainConfig

CHECKPOINT_SECONDS = 300.0  # wall time between checkpoints, whatever checkpoint_every says
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def deferred_stop_signals() -> Iterator[list[int]]:
    """Within the block, SIGINT/SIGTERM are recorded in the yielded list instead of acting (and the old
    handlers come back, so a second signal acts at once); on exit the recorded signal is raised again.
    A no-op off the main thread, where Python cannot install handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield []
        return
    caught: list[int] = []
    old = {s: signal.getsignal(s) for s in STOP_SIGNALS}

    def handler(signum, frame):
        caught.append(signum)
        for s, h in old.items():
            signal.signal(s, h)

    for s in STOP_SIGNALS:
        signal.signal(s, handler)
    try:
        yield caught
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if caught:
        signal.raise_signal(caught[0])


def batches(loader: ShardLoader, size: int) -> Iterator[dict]:
    """Endless batches of ``size`` samples, epoch after epoch (the loader reshuffles each epoch)."""
    if len(loader) == 0:
        raise ValueError(f"dataset {loader.ds.path} has no samples in split {loader.split!r}")
    buf = []  # carried across epochs: a split smaller than a batch still fills batches
    while True:
        for s in loader:
            buf.append(s)
            if len(buf) == size:
                yield collate(buf)
                buf = []


def val_batches(path: str, n: int, size: int) -> list[dict]:
    """The first ``n`` samples of the val split in store order (a fixed set), in batches; [] if none."""
    samples = list(itertools.islice(ShardLoader(path, "val", shuffle_buffer=0), n))
    return [collate(samples[i:i + size]) for i in range(0, len(samples), size)]


def _resume_state(out: str, cfg: TrainConfig, dhash: str, robot: Robot, overwrite: bool) -> dict | None:
    if overwrite or not os.path.exists(out):
        return None
    ck = load_checkpoint(out, robot.urdf_hash, map_location="cpu")
    if ck["dataset_hash"] != dhash:
        raise CheckpointError(f"{out} was trained on another dataset (hash {ck['dataset_hash']} != {dhash}); "
                              f"pass --overwrite to start over")
    try:
        theirs = dataclasses.replace(TrainConfig.from_dict(ck["train_config"]), steps=cfg.steps)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{out}: its train_config does not read ({type(e).__name__}: {e}); "
                              f"pass --overwrite to start over") from None
    if theirs != cfg:
        diff = [f.name for f in dataclasses.fields(cfg) if getattr(theirs, f.name) != getattr(cfg, f.name)]
        raise CheckpointError(f"{out} was trained with a different config ({', '.join(diff)} differ); "
                              f"pass --overwrite to start over")
    return ck


def plot_history(history: dict, path: str) -> None:
    """Training loss (smoothed) and validation loss against step, log scale, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    loss = np.asarray(history["loss"], float)
    if len(loss):
        w = max(1, len(loss) // 50)
        smooth = np.convolve(loss, np.ones(w) / w, mode="valid")
        ax.plot(np.arange(len(smooth)) + w, smooth, label="train (online model)")
    if history["val_step"]:
        ax.plot(history["val_step"], history["val_loss"], "o-", label="val (EMA model)")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss (FK m² + joint term)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    tmp = f"{path}.tmp{os.getpid()}.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def train(dataset: str, out: str, cfg: TrainConfig, overwrite: bool = False, device: str | None = None,
          robot: Robot | None = None, progress: bool = True, log: Callable[[str], None] = print) -> dict:
    """Train (or resume) to ``cfg.steps``; returns the history ``{loss, val_step, val_loss, step}``."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from diffusion.trainer import Trainer

    robot = robot or default_robot()
    ds = open_dataset(dataset)
    dhash = dataset_hash(ds.attrs)
    ck = _resume_state(out, cfg, dhash, robot, overwrite)
    trainer = Trainer(cfg, robot, device)
    history = {"loss": [], "val_step": [], "val_loss": []}
    if ck is not None:
        try:
            trainer.load_state(ck["state"])
        except (KeyError, TypeError, ValueError, RuntimeError) as e:  # weights-only, but not what we wrote
            why = f"{type(e).__name__}: {(str(e).splitlines() or [''])[0]}"
            raise CheckpointError(f"{out}: its training state does not load ({why}); pass --overwrite to "
                                  f"start over") from None
        history = ck["history"]
        log(f"resuming {out} at step {trainer.step} of {cfg.steps}")
    if trainer.step >= cfg.steps:
        log(f"{out} is already trained to step {trainer.step}")
        return {**history, "step": trainer.step}
    rng = np.random.default_rng([cfg.seed, trainer.step])
    train_iter = batches(ShardLoader(dataset, "train", cfg.shuffle_buffer, rng), cfg.batch)
    val = val_batches(dataset, cfg.val_samples, cfg.batch)
    if not val:
        log(f"warning: {dataset} has no val samples; training without validation loss")
    png = os.path.splitext(out)[0] + "_loss.png"

    def checkpoint():
        save_checkpoint(out, trainer.payload(dhash, history))
        plot_history(history, png)

    def validate():
        if val:
            history["val_step"].append(trainer.step)
            history["val_loss"].append(trainer.eval_loss(val))

    cols = (TextColumn("train"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
            TimeRemainingColumn())
    with deferred_stop_signals() as stop, Progress(*cols, disable=not progress) as bar:
        task = bar.add_task("train", total=cfg.steps, completed=trainer.step, info="")
        saved_at = time.monotonic()
        while trainer.step < cfg.steps:
            history["loss"].append(trainer.train_step(next(train_iter), rng))
            if trainer.step % cfg.val_every == 0:
                validate()
            due = trainer.step % cfg.checkpoint_every == 0 or time.monotonic() - saved_at >= CHECKPOINT_SECONDS
            if stop or due:
                checkpoint()
                saved_at = time.monotonic()
            if stop:
                log(f"{signal.Signals(stop[0]).name} at step {trainer.step}: checkpoint {out} (run again to resume)")
                return {**history, "step": trainer.step}
            recent = np.mean(history["loss"][-50:])
            vl = f" val {history['val_loss'][-1]:.2e}" if history["val_loss"] else ""
            bar.update(task, completed=trainer.step, info=f"loss {recent:.2e}{vl}")
    if not history["val_step"] or history["val_step"][-1] != trainer.step:
        validate()
    checkpoint()
    vl = f", val loss {history['val_loss'][-1]:.3e}" if history["val_loss"] else ""
    log(f"trained {trainer.step} steps{vl}: {out} (loss curve {png})")
    return {**history, "step": trainer.step}
