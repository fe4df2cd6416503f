"""The training stage: the seeder on a dataset's train split, validated on its val split.

Resumable: a checkpoint is written every ``checkpoint_every`` steps, every ``CHECKPOINT_SECONDS`` of wall
time, on SIGINT/SIGTERM (after the step in progress; the signal then takes its usual course) and at the end
(atomically), so a killed run loses minutes, not the run; and a run pointed at an existing checkpoint
continues from it if it was made by the same config on the same dataset (``steps`` and ``epochs`` may
grow); anything else is refused unless ``overwrite``. A run ends at the first of its step cap, its epoch
count and a plateau of the validation loss (:mod:`diffusion.stopping`), whose bookkeeping is read from the
validation history in the checkpoint: a resumed run stops where the uninterrupted one would. The
checkpoint holds the loader position and each step's noise and augmentation come from
``(seed, rank, step)``, so a resumed run on the same layout (processes, loader workers) continues the
data stream where it stopped (see :mod:`diffusion.data`).

Several processes (``nproc``, or under ``torchrun``): each rank trains on its share of every epoch with
``batch / N`` samples a step under DistributedDataParallel (gloo on CPU, nccl on CUDA); rank 0 alone
validates, writes checkpoints and reports, and its plateau decisions (learning-rate drops, the stop) reach
the other ranks in the all-reduce every step makes. A loss-curve PNG is written beside the checkpoint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np

from datagen.robot.model import Robot, default_robot
from datagen.store.dataset import DatasetError, open_dataset
from datagen.store.fingerprint import attrs_hash, dataset_hash
from datagen.store.loader import ShardLoader, collate
from diffusion.checkpoint import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from diffusion.config import FIELDS_BEFORE, TrainConfig
from diffusion.stopping import STOP_REASONS, Plateau, end_step, epochs_done, plateau

CHECKPOINT_SECONDS = 300.0  # wall time between checkpoints, whatever checkpoint_every says
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
LOADER_WORKERS = 1  # one process decodes the next batches while this one trains: the best of 0/1/2 on 2 cores
# A batch may not be larger than the train split (each step would hold every sample several times, and a
# mistyped batch would fill the memory before the first step) — unless it is this small: a smoke test's
# batch of 8 on a store of 4 samples is harmless.
SMALL_BATCH = 64
PEER_GRACE_SECONDS = 60.0  # after one training process failed, how long the others get before they are killed


class StopWhileLoading(Exception):
    """A stop signal that came while the training process waited for a batch (see :func:`deferred_stop_signals`)."""


@contextlib.contextmanager
def deferred_stop_signals(loading: list[bool] | None = None) -> Iterator[list[int]]:
    """Within the block, SIGINT/SIGTERM are recorded in the yielded list instead of acting (and the old
    handlers come back, so a second signal acts at once); on exit the recorded signal is raised again.
    While ``loading[0]`` is true (the process waits for data, which may take long: nothing is lost by
    leaving it), a signal also raises :class:`StopWhileLoading` at once. A no-op off the main thread,
    where Python cannot install handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield []
        return
    caught: list[int] = []
    old = {s: signal.getsignal(s) for s in STOP_SIGNALS}

    def handler(signum, frame):
        caught.append(signum)
        for s, h in old.items():
            signal.signal(s, h)
        if loading and loading[0]:
            loading[0] = False
            raise StopWhileLoading(signum)

    for s in STOP_SIGNALS:
        signal.signal(s, handler)
    try:
        yield caught
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if caught:
        signal.raise_signal(caught[0])


def worker_message(e: BaseException) -> str:
    """The message of an exception a DataLoader worker raised: torch re-raises it here with the worker's
    whole traceback as its text; the original message is the traceback's last line."""
    text = str(e)
    if "Original Traceback" not in text:
        return text
    last = [ln for ln in text.strip().splitlines() if ln.strip()][-1]
    return last.split(": ", 1)[1] if ": " in last else last


def val_batches(path: str, n: int, size: int) -> list[dict]:
    """The first ``n`` samples of the val split in store order (a fixed set), in batches; [] if none."""
    samples = list(itertools.islice(ShardLoader(path, "val", shuffle_buffer=0), n))
    return [collate(samples[i:i + size]) for i in range(0, len(samples), size)]


def _resume_state(out: str, cfg: TrainConfig, dhash: str, robot: Robot, overwrite: bool,
                  old_hash: str | None = None) -> dict | None:
    """The checkpoint at ``out`` to resume, or None (none there, or ``overwrite``); refused unless it was
    trained on the dataset of hash ``dhash`` (or ``old_hash``, the same dataset's hash as checkpoints
    recorded it before: :func:`~datagen.store.fingerprint.attrs_hash`) with ``cfg`` (``steps`` and ``epochs``
    aside; a field the checkpoint predates reads as :data:`~diffusion.config.FIELDS_BEFORE`)."""
    if overwrite or not os.path.exists(out):
        return None
    ck = load_checkpoint(out, robot.urdf_hash, map_location="cpu")
    if ck["dataset_hash"] not in (dhash, old_hash):
        raise CheckpointError(f"{out} was trained on another dataset (hash {ck['dataset_hash']} != {dhash}); "
                              f"pass --overwrite to start over")
    try:
        theirs = dataclasses.replace(TrainConfig.from_dict({**FIELDS_BEFORE, **ck["train_config"]}), steps=cfg.steps,
                                     epochs=cfg.epochs)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{out}: its train_config does not read ({type(e).__name__}: {e}); "
                              f"pass --overwrite to start over") from None
    if theirs != cfg:
        diff = [f.name for f in dataclasses.fields(cfg) if getattr(theirs, f.name) != getattr(cfg, f.name)]
        raise CheckpointError(f"{out} was trained with a different config ({', '.join(diff)} differ); "
                              f"pass --overwrite to start over")
    return ck


def plateau_of(history: dict, cfg: TrainConfig) -> Plateau:
    """The plateau bookkeeping of ``history``'s validation losses under ``cfg``."""
    return plateau(history["val_loss"], cfg.plateau_tol, cfg.patience, cfg.lr_drops)


def summary(history: dict, cfg: TrainConfig, step: int, samples: int, stopped: str | None) -> dict:
    """What a checkpoint records of its run (``training``): ``steps``, ``epochs`` over the ``samples`` of the
    train split, ``end_step`` (the step and epoch cap), ``best_step`` and ``best_val_loss`` (None without
    validation), ``lr_drop_steps`` and ``stopped`` (a key of :data:`~diffusion.stopping.STOP_REASONS`, None
    while it runs)."""
    p = plateau_of(history, cfg)
    return {"steps": step, "epochs": epochs_done(step, samples, cfg.batch), "train_samples": samples,
            "end_step": end_step(cfg.steps, cfg.epochs, samples, cfg.batch),
            "best_step": None if p.best is None else int(history["val_step"][p.best]),
            "best_val_loss": None if p.best is None else float(history["val_loss"][p.best]),
            "lr_drop_steps": [int(history["val_step"][i]) for i in p.drops], "stopped": stopped}


def describe(training: dict) -> str:
    """One line of a run's :func:`summary`: steps, epochs, best val loss and why it stopped."""
    best = "" if training["best_val_loss"] is None else (f", best val loss {training['best_val_loss']:.3e} at step "
                                                         f"{training['best_step']}")
    why = f": {STOP_REASONS[training['stopped']]}" if training["stopped"] else ""
    return f"{training['steps']} steps ({training['epochs']:.2f} epochs){best}{why}"


def plot_history(history: dict, path: str, training: dict | None = None) -> None:
    """Training loss (smoothed) and validation loss against step, log scale, as a PNG; with ``training`` (a
    :func:`summary`) the best validation point, the learning-rate drops and a title saying how the run ended."""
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
    if training is not None:
        for i, s in enumerate(training["lr_drop_steps"]):
            ax.axvline(s, color="grey", ls=":", label="learning rate dropped" if i == 0 else None)
        if training["best_step"] is not None:
            ax.plot([training["best_step"]], [training["best_val_loss"]], "*", ms=12, color="C3",
                    label="best val (kept)")
        ax.set_title(describe(training), fontsize=7)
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


def available_memory() -> tuple[int, int | None]:
    """``(host, gpu)`` bytes available now: the host's ``MemAvailable`` (the process's address-space or
    data limit where lower) and the current CUDA device's free memory (None without CUDA)."""
    import resource

    host = None
    try:
        with open("/proc/meminfo") as f:
            host = next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith("MemAvailable:"))
    except (OSError, StopIteration, ValueError):
        pass
    if host is None:
        host = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    for limit in (resource.RLIMIT_AS, resource.RLIMIT_DATA):
        soft = resource.getrlimit(limit)[0]
        if soft != resource.RLIM_INFINITY:
            host = min(host, soft)
    gpu = None
    import torch

    if torch.cuda.is_available():
        gpu = int(torch.cuda.mem_get_info()[0])
    return host, gpu


def check_step_memory(cfg: TrainConfig, ds, world: int, workers: int, device: str | None) -> None:
    """Refuse, in one line and before anything is allocated, a config whose training step needs more memory
    than the machine has available (:func:`diffusion.trainer.step_memory`, a lower bound: a refused config
    could not run; one that passes may still be tight)."""
    import torch

    from diffusion.trainer import step_memory

    H, W = (ds["views/depth"].shape[1:] if ds.n_views else (1, 1))
    data, activations = step_memory(cfg, int(H), int(W), world, max(1, workers))
    here = int(os.environ.get("LOCAL_WORLD_SIZE", world)) / world  # this machine's share of the processes
    cuda = torch.device(device).type == "cuda" if device else torch.cuda.is_available()
    host, gpu = available_memory()
    need_host = here * (data + (0 if cuda else activations))
    activations = activations / world / (2 if cuda and cfg.bf16 else 1)  # a GPU each; bf16 halves it
    what = (f"batch {cfg.batch}, shuffle_buffer {cfg.shuffle_buffer}, {H}x{W} views, model image_size "
            f"{cfg.model.image_size}")
    if need_host > host:
        raise ValueError(f"a training step needs at least {need_host / 2**30:.1f} GiB of memory ({what}), more "
                         f"than the {host / 2**30:.1f} GiB available: lower batch or shuffle_buffer")
    if cuda and gpu is not None and activations > gpu:
        raise ValueError(f"a training step needs at least {activations / 2**30:.1f} GiB of GPU memory ({what}), "
                         f"more than the {gpu / 2**30:.1f} GiB free: lower batch")


def _prepare(dataset: str, out: str, cfg: TrainConfig, overwrite: bool, robot: Robot, world: int, workers: int,
             rank: int = 0, device: str | None = None):
    """Everything that can refuse a run, before a model is built: returns the dataset hash, the checkpoint
    to resume (or None), the loader position and a note about it, and this rank's sample stream."""
    from diffusion.data import LoaderPosition, TrainingSamples

    if cfg.batch % world:
        raise ValueError(f"batch {cfg.batch} is not a multiple of the {world} processes (each takes batch / N "
                         f"samples a step): change batch or the number of processes")
    if workers < 0:
        raise ValueError(f"loader workers must be >= 0, got {workers}")
    ds = open_dataset(dataset)
    dhash = dataset_hash(dataset)
    # an old checkpoint resumes on its dataset, and is saved on with dhash from then on
    ck = _resume_state(out, cfg, dhash, robot, overwrite, old_hash=attrs_hash(ds.attrs))
    loader = ShardLoader(dataset, "train", shuffle_buffer=0)
    if len(loader) == 0:
        raise ValueError(f"dataset {dataset} has no samples in split 'train'")
    if cfg.batch > max(len(loader), SMALL_BATCH):
        raise ValueError(f"batch {cfg.batch} is larger than the train split of {dataset} ({len(loader)} samples): "
                         f"lower batch to at most {max(len(loader), SMALL_BATCH)}")
    check_step_memory(cfg, ds, world, workers, device)
    try:
        step = int(ck["state"]["step"]) if ck is not None else 0
        saved = ck["state"].get("loader") if ck is not None else None
        position, note = LoaderPosition.resumed(saved, step, len(loader), world, workers, cfg.batch // world)
    except (TypeError, ValueError, AttributeError) as e:
        raise CheckpointError(f"{out}: its step or loader position does not read ({type(e).__name__}: {e}); "
                              f"pass --overwrite to start over") from None
    samples = TrainingSamples(loader, cfg.shuffle_buffer, cfg.seed, position, step, rank)
    return dhash, ck, position, note, samples


def train(dataset: str, out: str, cfg: TrainConfig, overwrite: bool = False, device: str | None = None,
          robot: Robot | None = None, progress: bool = True, log: Callable[[str], None] = print,
          workers: int = LOADER_WORKERS, nproc: int = 1) -> dict:
    """Train (or resume) until ``cfg``'s step cap, epoch count or val-loss plateau, with ``workers`` DataLoader
    workers per process; returns the history ``{loss, val_step, val_loss, step, training}`` (``training``: the
    run's :func:`summary`). ``nproc > 1`` spawns that many processes (DDP); under ``torchrun`` (``WORLD_SIZE``
    set) this process is one rank of its world."""
    robot = robot or default_robot()
    world_env = int(os.environ.get("WORLD_SIZE", "1"))
    if nproc < 1:
        raise ValueError(f"the number of processes must be >= 1, got {nproc}")
    if nproc > 1 and world_env > 1:
        raise ValueError(f"--nproc {nproc} under torchrun, which started {world_env} processes already: drop --nproc")
    world = max(nproc, world_env)
    rank = int(os.environ.get("RANK", "0")) if world_env > 1 else 0
    prepared = _prepare(dataset, out, cfg, overwrite, robot, world, workers, rank, device)
    ck, samples = prepared[1], len(prepared[4].loader)
    if ck is not None:
        step = int(ck["state"]["step"])
        ended = "plateau" if plateau_of(ck["history"], cfg).converged else \
            "steps" if step >= cfg.steps else "epochs" if step >= end_step(cfg.steps, cfg.epochs, samples, cfg.batch) \
            else None
        if ended:
            training = summary(ck["history"], cfg, step, samples, ended)
            if rank == 0:
                log(f"{out} is already trained: {describe(training)}")
            return {**ck["history"], "step": step, "training": training}
    kw = dict(dataset=dataset, out=out, cfg=cfg, overwrite=overwrite, device=device, robot=robot, progress=progress,
              workers=workers)
    if nproc == 1:
        return _run(rank, world, init_method="env://" if world > 1 else None, log=log, prepared=prepared, **kw)
    del prepared, ck  # the spawned ranks read the checkpoint themselves
    _spawn(nproc, kw)
    ck = load_checkpoint(out, robot.urdf_hash, map_location="cpu")
    return {**ck["history"], "step": int(ck["state"]["step"]), "training": ck.get("training")}


def _rank_device(device: str | None, world: int, rank: int):
    import torch

    dev = torch.device(device) if device is not None else torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if dev.type == "cuda" and world > 1:
        local = int(os.environ.get("LOCAL_RANK", rank))
        dev = torch.device("cuda", local)
        torch.cuda.set_device(dev)
    return dev


def _agree(loss: float, stop: bool, drops: int, converged: bool, lead: bool, world: int, device
           ) -> tuple[float, bool, int, bool]:
    """The mean loss over the ranks, whether any rank was asked to stop, and rank 0's learning-rate drops and
    plateau stop (it alone validates), in one all-reduce."""
    if world == 1:
        return loss, stop, drops, converged
    import torch
    import torch.distributed as dist

    t = torch.tensor([loss, float(stop), drops if lead else 0, float(converged and lead)], dtype=torch.float64,
                     device=device)
    dist.all_reduce(t)
    return float(t[0]) / world, bool(t[1] > 0), int(t[2]), bool(t[3] > 0)


def _run(rank: int, world: int, dataset: str, out: str, cfg: TrainConfig, overwrite: bool, device: str | None,
         robot: Robot, progress: bool, log: Callable[[str], None], workers: int, init_method: str | None,
         prepared: tuple | None = None) -> dict:
    """One rank's training (the only one when ``world == 1``); ``prepared``: :func:`_prepare`'s result."""
    import torch.distributed as dist
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from diffusion.data import batches, data_loader
    from diffusion.model import decoded
    from diffusion.trainer import Trainer

    dhash, ck, position, note, samples = prepared or _prepare(dataset, out, cfg, overwrite, robot, world, workers,
                                                              rank, device)
    del prepared
    dev = _rank_device(device, world, rank)
    lead = rank == 0
    if world > 1:
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo", init_method=init_method, rank=rank,
                                world_size=world)
    try:
        trainer = Trainer(cfg, robot, dev)
        n_train = len(samples.loader)
        end = end_step(cfg.steps, cfg.epochs, n_train, cfg.batch)
        trainer.horizon = end
        history = {"loss": [], "val_step": [], "val_loss": []}
        if ck is not None:
            try:
                trainer.load_state(ck["state"])
            except (KeyError, TypeError, ValueError, RuntimeError) as e:  # weights-only, but not what we wrote
                why = f"{type(e).__name__}: {(str(e).splitlines() or [''])[0]}"
                raise CheckpointError(f"{out}: its training state does not load ({why}); pass --overwrite to "
                                      f"start over") from None
            history = ck["history"]
            if lead:
                log(f"resuming {out} at step {trainer.step} of {end}" + (f" ({note})" if note else ""))
        ck_step = None if ck is None else trainer.step
        del ck  # the resumed tensors are in the trainer now
        if world > 1:
            trainer.distribute()
        state = plateau_of(history, cfg)  # every rank reads it from the same checkpoint
        applied = len(state.drops)  # learning-rate drops made so far
        trainer.lr_scale = cfg.lr_drop ** applied  # the saved optimizer holds the rate already
        if lead and ck_step is not None and cfg.patience and state.best is not None:
            log(f"plateau bookkeeping: best val loss {history['val_loss'][state.best]:.3e} at step "
                f"{history['val_step'][state.best]}, {state.waiting} of {cfg.patience} evaluations since without "
                f"improvement, {applied} of {cfg.lr_drops} learning-rate drops")
        val = [decoded(trainer.norm, cfg.model, b) for b in val_batches(dataset, cfg.val_samples, cfg.batch)] \
            if lead else []
        if lead and not val:
            log(f"warning: {dataset} has no val samples; training without validation loss"
                + (" or plateau stop" if cfg.patience else ""))
        png = os.path.splitext(out)[0] + "_loss.png"

        def checkpoint(stopped: str | None = None):
            training = summary(history, cfg, trainer.step, n_train, stopped)
            save_checkpoint(out, trainer.payload(dhash, history, position.to_dict(), training))
            plot_history(history, png, training)
            return training

        def validate() -> Plateau:
            """Evaluate, keep the best EMA weights, and return the plateau bookkeeping."""
            if val:
                history["val_step"].append(trainer.step)
                history["val_loss"].append(trainer.eval_loss(val))
                now = plateau_of(history, cfg)
                if now.best == len(history["val_loss"]) - 1:
                    trainer.keep_best(history["val_loss"][-1])
                return now
            return state

        cols = (TextColumn("train"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                TimeRemainingColumn())
        # one process: a stop signal while it waits for data ends the wait (with several, every rank must
        # reach the same collective, so a stop waits for the step)
        loading = [False]
        with deferred_stop_signals(loading if world == 1 else None) as stop, \
                batches(data_loader(samples, trainer.norm, cfg.model)) as train_iter, \
                Progress(*cols, disable=not (progress and lead)) as bar:
            task = bar.add_task("train", total=end, completed=trainer.step, info="")
            saved_at = time.monotonic()
            while trainer.step < end and not state.converged:
                rng = np.random.default_rng([cfg.seed, rank, trainer.step])
                try:
                    try:
                        if world == 1 and stop:  # a signal between steps (during validation or a checkpoint)
                            raise StopWhileLoading(stop[0])
                        loading[0] = world == 1
                        batch = next(train_iter)
                    except DatasetError as e:  # from a loader worker, wrapped in torch's traceback text
                        raise DatasetError(worker_message(e)) from None
                    finally:
                        loading[0] = False
                except StopWhileLoading:
                    batch = None
                if batch is None:  # stopped while the batch loaded: what is trained so far is kept
                    why = signal.Signals(stop[0]).name
                    if trainer.step > 0 or ck_step is not None:
                        checkpoint("signal")
                        log(f"{why} while loading data at step {trainer.step}: checkpoint {out} (run again to "
                            f"resume)")
                    else:
                        log(f"{why} while loading data, before the first step: nothing to keep")
                    return {**history, "step": trainer.step,
                            "training": summary(history, cfg, trainer.step, n_train, "signal")}
                loss = trainer.train_step(batch, rng)
                if lead and trainer.step % cfg.val_every == 0:  # before the all-reduce that shares its verdict
                    state = validate()
                loss, stopping, drops, converged = _agree(loss, bool(stop), len(state.drops), state.converged,
                                                          lead, world, dev)
                history["loss"].append(loss)
                if not lead:  # rank 0's verdict; its drop steps are read from the history it writes
                    state = dataclasses.replace(state, drops=(0,) * drops, converged=converged)
                if drops != applied:
                    applied = drops
                    trainer.set_lr_scale(cfg.lr_drop ** drops)
                    if lead:
                        log(f"val loss plateaued at step {trainer.step}: learning rate x {cfg.lr_drop} "
                            f"({drops} of {cfg.lr_drops} drops)")
                due = trainer.step % cfg.checkpoint_every == 0 or time.monotonic() - saved_at >= CHECKPOINT_SECONDS
                if converged:  # rank 0 checkpoints below, before a signal that came with it acts
                    break
                if lead and (stopping or due):
                    checkpoint("signal" if stopping else None)
                    saved_at = time.monotonic()
                if stopping:
                    why = signal.Signals(stop[0]).name if stop else "a stop signal to another process"
                    if lead:
                        log(f"{why} at step {trainer.step}: checkpoint {out} (run again to resume)")
                    return {**history, "step": trainer.step,
                            "training": summary(history, cfg, trainer.step, n_train, "signal")}
                recent = np.mean(history["loss"][-50:])
                vl = f" val {history['val_loss'][-1]:.2e}" if history["val_loss"] else ""
                if cfg.patience and state.best is not None:
                    vl += f" (best {history['val_loss'][state.best]:.2e}, {state.waiting}/{cfg.patience} not better)"
                bar.update(task, completed=trainer.step, info=f"loss {recent:.2e}{vl}")
            stopped = "plateau" if state.converged else "steps" if trainer.step >= cfg.steps else "epochs"
            if lead:
                if not state.converged and (not history["val_step"] or history["val_step"][-1] != trainer.step):
                    validate()  # the last model's val loss (it may be the best)
                checkpoint(stopped)
            training = summary(history, cfg, trainer.step, n_train, stopped)
        if lead:
            log(f"trained {describe(training)}: {out} (loss curve {png}; the planners load the "
                f"{'best' if trainer.best is not None else 'last'} EMA weights)")
        return {**history, "step": trainer.step, "training": training}
    finally:
        if world > 1:
            dist.destroy_process_group()


def _rank_main(rank: int, world: int, init_method: str, errors: str, kw: dict) -> None:
    """A spawned rank: out of the terminal's process group (the parent forwards signals, once), and a
    failure reported to the parent as one line in ``errors/rank{rank}``."""
    os.setpgrp()
    try:
        _run(rank, world, init_method=init_method, log=lambda m: print(m, flush=True), **kw)
    except KeyboardInterrupt:  # the forwarded Ctrl-C, after the checkpoint: no traceback
        sys.exit(128 + signal.SIGINT)
    except Exception as e:
        first = (str(e).splitlines() or [""])[0]
        with open(os.path.join(errors, f"rank{rank}"), "w") as f:  # our errors are one-line ValueErrors
            f.write(first if isinstance(e, ValueError) else f"{type(e).__name__}: {first}")
        sys.exit(1)


def _spawn(nproc: int, kw: dict) -> None:
    """Run ``nproc`` ranks of :func:`_run` in spawned processes and wait for them; SIGINT/SIGTERM to this
    process are forwarded to them (each finishes its step, rank 0 checkpoints) and then raised here."""
    import torch.multiprocessing as mp

    from pipelines.executor import PipelineError

    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory(prefix="seeder-train-") as tmp:
        init = f"file://{os.path.join(tmp, 'rendezvous')}"  # a file store: no port to pick or race for
        procs = [ctx.Process(target=_rank_main, args=(r, nproc, init, tmp, kw)) for r in range(nproc)]
        caught: list[int] = []

        def forward(signum, frame):
            caught.append(signum)
            for p in procs:
                if p.pid is not None and p.exitcode is None:
                    os.kill(p.pid, signum)

        on_main = threading.current_thread() is threading.main_thread()
        old = {s: signal.getsignal(s) for s in STOP_SIGNALS} if on_main else {}
        for s in old:
            signal.signal(s, forward)
        try:
            for p in procs:
                p.start()
            kill_at = None
            while any(p.exitcode is None for p in procs):
                procs[0].join(0.2)
                if kill_at is None and any(p.exitcode not in (None, 0) for p in procs):
                    kill_at = time.monotonic() + PEER_GRACE_SECONDS  # a peer may wait forever in a collective
                if kill_at is not None and time.monotonic() > kill_at:
                    for p in procs:
                        if p.exitcode is None:
                            p.kill()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        if caught:
            signal.raise_signal(caught[0])
        for r in range(nproc):
            path = os.path.join(tmp, f"rank{r}")
            if os.path.exists(path):
                raise PipelineError(f"training process {r} of {nproc} failed: {open(path).read()}")
        bad = [(r, p.exitcode) for r, p in enumerate(procs) if p.exitcode != 0]
        if bad:
            raise PipelineError(f"training process {bad[0][0]} of {nproc} exited with code {bad[0][1]}")
