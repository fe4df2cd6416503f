"""The training stage on a real (tiny) zarr store, its CLI, and the diffusion planners on its problems."""

import os

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from benchmark.protocol import PlanError, Query, as_plan
from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.store.dataset import ARRAYS, DatasetWriter, open_dataset, scenes_to_columns
from datagen.world.scene import Cuboid, Scene
from diffusion.checkpoint import CheckpointError
from diffusion.config import ModelConfig, TrainConfig
from pipelines.train import train

torch.set_num_threads(1)
TINY = ModelConfig(image_size=16, patch=8, vit_dim=32, vit_layers=1, vit_heads=2, problem_dim=32,
                   unet_channels=(16, 32, 64), step_dim=32)
CFG = TrainConfig(model=TINY, steps=150, batch=8, lr=3e-3, warmup=10, ema_decay=0.9, points_per_link=2,
                  shuffle_buffer=16, val_every=50, val_samples=8, checkpoint_every=50)
PER_SCENE = 4


def write_store(path: str) -> None:
    """Three scenes (train, val, test) with a small box out of the arm's way, short smooth motions near the
    neutral pose as expert trajectories, and one rendered 64 x 64 view per scene."""
    from render.cameras import sample_cameras
    from render.depth import DepthRenderer

    robot = default_robot()
    rng = np.random.default_rng(0)
    scene = Scene.from_primitives("tabletop", cuboids=[Cuboid(np.array([0.7, 0.6, 0.1]), np.array([0.1, 0.1, 0.2]),
                                                              np.array([1.0, 0, 0, 0]))])
    cols = scenes_to_columns([scene] * 3)
    cols["split"] = np.array([0, 1, 2], np.int8)
    P = 3 * PER_SCENE
    q0 = NEUTRAL_Q + rng.uniform(-0.3, 0.3, (P, 7))
    q1 = q0 + rng.uniform(-0.3, 0.3, (P, 7))
    s = np.linspace(0, 1, 32)[None, :, None]
    traj = q0[:, None] + (q1 - q0)[:, None] * (s * s * (3 - 2 * s))
    with DepthRenderer(64) as r:
        cams = [sample_cameras(scene, rng, 64)[0] for _ in range(3)]
        depth = np.stack([r.render(scene, K, T) for K, T in cams])
    views = -np.ones((P, 4), np.int32)
    views[:, 0] = np.repeat(np.arange(3), PER_SCENE)
    blocks = {f"scenes/{k}": v for k, v in cols.items()}
    blocks.update({
        "problems/scene": np.repeat(np.arange(3), PER_SCENE).astype(np.int32),
        "problems/origin": np.zeros(P, np.int8), "problems/start_q": traj[:, 0], "problems/goal_pose":
        robot.ee_pose(traj[:, -1]), "problems/goal_q": traj[:, -1], "problems/goal_ik": traj[:, -1:],
        "problems/n_goal_ik": np.ones(P, np.int32), "problems/trajectory": traj.astype(np.float32),
        "problems/dt": np.full(P, 0.05), "problems/graph_planner": np.arange(P) % 2 == 0,
        "problems/solve_time": np.zeros(P, np.float32), "problems/iterations": np.zeros(P, np.int32),
        "problems/views": views, "views/scene": np.arange(3, dtype=np.int32),
        "views/depth": np.round(depth * 1000).astype(np.uint16), "views/K": np.stack([K for K, _ in cams]),
        "views/T_base_cam": np.stack([T for _, T in cams])})
    blocks = {k: np.asarray(v, dtype=ARRAYS[k].dtype) for k, v in blocks.items()}
    w = DatasetWriter(path, {"scenes": 3, "problems": P, "views": 3},
                      {"K": 1, "C": 0, "G": 1, "M": 4, "H": 64, "W": 64},
                      {"schema": "seeder-dataset", "version": 1, "seed": 0, "config": {"note": "test store"}})
    w.append(blocks)
    w.close()


@pytest.fixture(scope="module")
def trained(training_store, tmp_path_factory):
    """A model trained on the shared store (conftest.training_store, written by :func:`write_store`)."""
    out = str(tmp_path_factory.mktemp("diffusion") / "models" / "m.pt")
    logs = []
    history = train(training_store, out, CFG, device="cpu", progress=False, log=logs.append)
    return training_store, out, history, logs


def test_training_writes_checkpoint_curve_and_validation(trained):
    store, out, history, logs = trained
    assert os.path.exists(out) and os.path.exists(out.replace(".pt", "_loss.png"))
    assert history["step"] == CFG.steps and len(history["loss"]) == CFG.steps
    assert history["val_step"] == [50, 100, 150]
    assert all(np.isfinite(v) and v > 0 for v in history["val_loss"])  # 4 train problems: no generalisation
    assert np.mean(history["loss"][-20:]) < 0.2 * np.mean(history["loss"][:10])
    assert "trained 150 steps" in logs[-1]


def test_resume_extends_and_refuses_mismatches(trained, tmp_path):
    import dataclasses
    import shutil

    store, out, history, _ = trained
    copy = str(tmp_path / "m.pt")
    shutil.copy(out, copy)
    logs = []
    again = train(store, copy, CFG, device="cpu", progress=False, log=logs.append)
    assert again["step"] == CFG.steps and "already trained" in logs[-1]
    more = train(store, copy, dataclasses.replace(CFG, steps=CFG.steps + 5), device="cpu", progress=False,
                 log=logs.append)
    assert more["step"] == CFG.steps + 5 and len(more["loss"]) == CFG.steps + 5
    assert any("resuming" in m and "step 150" in m for m in logs)
    with pytest.raises(CheckpointError, match=r"different config \(lr differ\).*--overwrite"):
        train(store, copy, dataclasses.replace(CFG, lr=1e-3), device="cpu", progress=False, log=logs.append)
    other = str(tmp_path / "other.zarr")
    shutil.copytree(store, other)
    import zarr

    zarr.open_group(other, mode="r+").attrs["seed"] = 1
    with pytest.raises(CheckpointError, match="trained on another dataset"):
        train(other, copy, CFG, device="cpu", progress=False, log=logs.append)


def test_cli_errors_are_one_line(trained, tmp_path):
    from pipelines.cli import app

    store, out, _, _ = trained
    res = CliRunner().invoke(app, ["train", "--dataset", str(tmp_path / "missing.zarr"), "--out",
                                   str(tmp_path / "x.pt")])
    assert res.exit_code == 1 and "no dataset at" in res.output and len(res.output.strip().splitlines()) == 1
    bad = tmp_path / "c.yaml"
    bad.write_text("stepz: 3\n")
    res = CliRunner().invoke(app, ["train", "--dataset", store, "--config", str(bad)])
    assert res.exit_code == 1 and "unknown training config keys" in res.output


@pytest.mark.parametrize("mode", ["depth", "mesh"])
def test_planners_return_valid_trajectories(trained, mode):
    from benchmark.planners.diffusion import diffusion_only, diffusion_paper

    store, out, _, _ = trained
    ds = open_dataset(store)
    robot = default_robot()
    # a training problem: the tiny model has seen it, so its samples are near a solution; the paper's
    # IK-free planner at 200 iterations (one of its settings): the tiny model's samples need more than 50
    j = 1
    p = ds.problem(j)
    q = Query(problem=j, start_q=p.start_q, goal_pose=p.goal_pose, robot=robot, views=tuple(ds.views_of(j)),
              scene=ds.scene(p.scene) if mode == "mesh" else None, seed=3)
    seeded = diffusion_paper(checkpoint=out, iters=200, device="cpu")
    for planner in (seeded, diffusion_only(checkpoint=out, device="cpu")):
        plan = as_plan(planner.plan(q))
        assert plan is not None, f"{type(planner).__name__} found no trajectory for an easy problem"
        assert plan.waypoints.shape == (32, 7) and plan.dt > 0
        assert robot.limits.within(plan.waypoints).all()
        np.testing.assert_allclose(plan.waypoints[0], p.start_q, atol=1e-9)
        assert "encode_sample" in plan.phase_times
    # the optimized plan reaches the goal (the optimizer's 5 mm acceptance)
    plan = seeded.plan(q)
    assert np.linalg.norm(robot.ee_pose(plan.waypoints[-1])[:3] - p.goal_pose[:3]) < 0.005
    assert {"perception", "encode_sample", "optimize"} <= set(plan.phase_times)


def test_goal_inpainting_pins_both_ends_and_plans(trained):
    from benchmark.planners.diffusion import diffusion
    from diffusion.seeder import Seeder

    store, out, _, _ = trained
    ds = open_dataset(store)
    robot = default_robot()
    p = ds.problem(2)
    view = ds.views_of(2)[0]
    goals = p.goal_q + np.array([[0.0], [0.05], [-0.05]])  # any three ends: the test is the pinning
    q = Seeder.load(out, device="cpu").sample(view, p.start_q, p.goal_pose, n=7, goal_q=goals)
    np.testing.assert_allclose(q[:, 0], np.broadcast_to(p.start_q, (7, 7)), atol=1e-12)
    np.testing.assert_allclose(q[:, -1], goals[np.arange(7) % 3], atol=1e-12)
    query = Query(problem=2, start_q=p.start_q, goal_pose=p.goal_pose, robot=robot, views=(view,),
                  scene=ds.scene(p.scene), seed=1)
    for early_stop in (False, True):
        plan = as_plan(diffusion(checkpoint=out, goal_ik=True, early_stop=early_stop, device="cpu").plan(query))
        assert plan is not None and "ik" in plan.phase_times
        assert np.linalg.norm(robot.ee_pose(plan.waypoints[-1])[:3] - p.goal_pose[:3]) < 0.005


def test_planner_errors(tmp_path, trained):
    from benchmark.planners.diffusion import diffusion, diffusion_paper

    with pytest.raises(CheckpointError, match="checkpoint not found"):
        diffusion(checkpoint=str(tmp_path / "none.pt"))
    store, out, _, _ = trained
    planner = diffusion(checkpoint=out, device="cpu")
    q = Query(problem=0, start_q=NEUTRAL_Q, goal_pose=default_robot().ee_pose(NEUTRAL_Q), robot=default_robot(),
              views=(), scene=open_dataset(store).scene(0))
    with pytest.raises(PlanError, match="needs a depth view") as err:  # recorded as status no_view
        planner.plan(q)
    assert err.value.reason == "no_view"
    with pytest.raises(ValueError, match=r"denoising steps must be in \[1, 100\]"):
        diffusion(checkpoint=out, denoise_steps=0)
    with pytest.raises(ValueError, match="diffusion-paper solves no IK"):
        diffusion_paper(checkpoint=out, goal_ik=True)


def test_the_seeded_planner_says_why_a_start_is_invalid(trained):
    """Before any sampling, in the expert's words (datagen.planning.expert.start_invalid)."""
    from benchmark.planners.diffusion import diffusion

    store, out, _, _ = trained
    start = NEUTRAL_Q.copy()
    start[3] = 0.5  # joint 4's range ends below 0
    q = Query(problem=0, start_q=start, goal_pose=default_robot().ee_pose(NEUTRAL_Q), robot=default_robot(),
              views=(), scene=open_dataset(store).scene(0))
    with pytest.raises(PlanError, match=r"start outside the joint limits \(joint 4 at 0.5000 rad") as err:
        diffusion(checkpoint=out, device="cpu").plan(q)
    assert err.value.reason == "no_solution"
