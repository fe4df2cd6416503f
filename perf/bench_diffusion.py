"""Diffusion-seeder figures (default CPU model, one torch thread): sampling, one training step."""

import numpy as np

from perf import bench, median_time


def _setup(batch: int):
    import torch

    from datagen.robot.model import NEUTRAL_Q, default_robot
    from datagen.world.types import View
    from diffusion.config import TrainConfig
    from diffusion.trainer import Trainer
    from render.cameras import intrinsics, look_at

    torch.set_num_threads(1)
    robot = default_robot()
    trainer = Trainer(TrainConfig(batch=batch), robot, "cpu")
    rng = np.random.default_rng(0)
    view = View(depth=rng.uniform(0.5, 2.0, (256, 256)).astype(np.float32), K=intrinsics(256),
                T_base_cam=look_at(np.array([1.6, 0.0, 1.0]), np.array([0.5, 0.0, 0.3])))
    q0 = NEUTRAL_Q + rng.uniform(-0.5, 0.5, (batch, 7))
    traj = q0[:, None] + np.linspace(0, 1, 32)[None, :, None] * rng.uniform(-0.5, 0.5, (batch, 1, 7))
    batch_d = {"depth": np.repeat(view.depth[None], batch, 0), "K": np.repeat(view.K[None], batch, 0),
               "T_base_cam": np.repeat(view.T_base_cam[None], batch, 0), "start_q": traj[:, 0],
               "goal_pose": robot.ee_pose(traj[:, -1]), "trajectory": traj, "graph_planner": np.zeros(batch, bool)}
    return robot, trainer, view, batch_d


def _load() -> float:
    with open("/proc/loadavg") as f:
        return float(f.read().split()[0])


@bench("diffusion_sample_12x5")
def diffusion_sample_12x5():
    """One planner query's sampling phase on one torch thread: decode and encode one 256² view, then 5 DDIM steps
    for 12 samples. median_s / p98_s: the packed path (``Seeder.sample``, the default); baseline /
    baseline_p98_s: the module-by-module path it replaced (``packed=False``), timed in the same run, the two
    alternating call by call so that load on a shared machine falls on both alike. ``cpu_*``: the same in this
    process's CPU time. ``steps_1_s`` / ``steps_2_s``: the packed path with 1 and 2 DDIM steps (cost only: whether
    fewer steps seed as well is a question for a trained model, ``scripts/seed_quality.py --steps``).
    ``unet_gflop_step``: the UNet's arithmetic for one step of 12 samples. The weights are random (the default
    model's initialisation): the cost does not depend on their values."""
    import time

    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from diffusion.seeder import Seeder

    robot, trainer, view, b = _setup(1)
    seeder = Seeder(trainer.ema, trainer.norm, trainer.schedule, trainer.device, robot)
    start, goal = b["start_q"][0], b["goal_pose"][0]
    load0, n = _load(), 30
    runs = {"packed": lambda: seeder.sample(view, start, goal, n=12, steps=5),
            "module": lambda: seeder.sample(view, start, goal, n=12, steps=5, packed=False)}
    wall = {k: np.empty(n) for k in runs}
    cpu = {k: np.empty(n) for k in runs}
    for fn in runs.values():  # warm-up (and the packed weights made once)
        fn(), fn()
    for i in range(n):
        for k, fn in runs.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[k][i], cpu[k][i] = time.perf_counter() - t0, time.process_time() - c0
    fewer = {s: median_time(lambda s=s: seeder.sample(view, start, goal, n=12, steps=s), n=n)[0] for s in (1, 2)}
    cfg = seeder.net.cfg
    with torch.no_grad(), FlopCounterMode(display=False) as flops:
        seeder.net(torch.zeros(12, 32, 7), torch.full((12,), 99), torch.zeros(12, cfg.vit_dim + cfg.problem_dim))

    def med(a):
        return float(np.median(a))

    def p98(a):
        return float(np.percentile(a, 98))

    return {"median_s": med(wall["packed"]), "p98_s": p98(wall["packed"]), "n": n,
            "baseline": med(wall["module"]), "baseline_p98_s": p98(wall["module"]),
            "ratio": med(wall["packed"]) / med(wall["module"]),
            "cpu_median_s": med(cpu["packed"]), "cpu_p98_s": p98(cpu["packed"]),
            "cpu_baseline": med(cpu["module"]), "cpu_baseline_p98_s": p98(cpu["module"]),
            "steps_1_s": fewer[1], "steps_2_s": fewer[2], "goal_s": 0.015,
            "unet_gflop_step": flops.get_total_flops() / 1e9, "samples": 12, "steps": 5,
            "threads": torch.get_num_threads(), "load_before": load0, "load_after": _load(), "weights": "random init"}


@bench("diffusion_train_step")
def diffusion_train_step():
    """One AdamW step of the default model on a batch of 32 (augmentation, FK loss, EMA included)."""
    _, trainer, _, b = _setup(32)
    rng = np.random.default_rng(0)
    med, _ = median_time(lambda: trainer.train_step(b, rng), n=10)
    return {"median_s": med, "n": 10, "batch": 32, "steps_per_30min": int(1800 / med)}


@bench("diffusion_loader")
def diffusion_loader():
    """Training batches (32 samples, views decoded to the default model's 64² points) through a torch DataLoader
    with 0, 1 and 2 workers over the ``loader_samples`` store (256² views, 1536 train samples), one epoch after
    the first batch; median_s: seconds a batch with 1 worker (the training default); baseline: with 0."""
    import shutil
    import tempfile
    import time

    from datagen.robot.model import default_robot
    from datagen.store.loader import ShardLoader
    from diffusion.config import ModelConfig
    from diffusion.data import LoaderPosition, TrainingSamples, batches, data_loader
    from diffusion.normalise import Normalisation
    from perf.bench_dataset import _columns, _write

    norm, cfg, batch = Normalisation.for_robot(default_robot()), ModelConfig(), 32
    tmp = tempfile.mkdtemp()
    try:
        path = f"{tmp}/d.zarr"
        _write(path, _columns(np.random.default_rng(0)))  # every scene in the train split
        per_batch = {}
        for workers in (0, 1, 2):
            position = LoaderPosition(0, 0, 1, workers, batch)
            samples = TrainingSamples(ShardLoader(path, "train", 0), 1024, 0, position, 0)
            n = samples.epoch_size // batch
            with batches(data_loader(samples, norm, cfg)) as it:
                next(it)  # start-up: workers forked, first shards read
                t0 = time.perf_counter()
                for _ in range(n):
                    next(it)
                per_batch[workers] = (time.perf_counter() - t0) / n
    finally:
        shutil.rmtree(tmp)
    return {"median_s": per_batch[1], "n": n, "baseline": per_batch[0], "ratio": per_batch[1] / per_batch[0],
            **{f"samples_per_s_{w}_workers": batch / s for w, s in per_batch.items()}}


def export_figures(model=None) -> dict:
    """Size [MB] and median load time [s] (``Seeder.load`` on the CPU, 5 loads) of a training checkpoint and
    of its model export, for ``model`` (default: the CPU default; ``diffusion.config.PAPER_MODEL`` for the
    paper's). The optimizer's moments are made by one AdamW step on zero gradients (their size is what counts)."""
    import os
    import tempfile

    import torch

    from datagen.robot.model import default_robot
    from diffusion.checkpoint import export_model, save_checkpoint
    from diffusion.config import ModelConfig, TrainConfig
    from diffusion.seeder import Seeder
    from diffusion.trainer import Trainer

    torch.set_num_threads(1)
    robot = default_robot()
    trainer = Trainer(TrainConfig(model=model or ModelConfig()), robot, "cpu")
    for p in trainer.net.parameters():
        p.grad = torch.zeros_like(p)
    trainer.opt.step()
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        ck, ex = f"{tmp}/m.pt", f"{tmp}/m.model.pt"
        save_checkpoint(ck, trainer.payload("perf", {"loss": [], "val_step": [], "val_loss": []}))
        del trainer
        export_model(ck, ex, robot.urdf_hash)
        for name, path in (("checkpoint", ck), ("export", ex)):
            out[f"{name}_MB"] = os.path.getsize(path) / 1e6
            out[f"{name}_load_s"], _ = median_time(lambda path=path: Seeder.load(path, device="cpu", robot=robot),
                                                   n=5, warmup=1)
    return out


@bench("diffusion_export_load")
def diffusion_export_load():
    """Loading the default model for inference from its model export vs its training checkpoint (size, time);
    the paper model's figures: ``export_figures(PAPER_MODEL)`` (docs/diffusion.md)."""
    f = export_figures()
    return {"median_s": f["export_load_s"], "n": 5, "baseline": f["checkpoint_load_s"],
            "ratio": f["export_load_s"] / f["checkpoint_load_s"], **f}
