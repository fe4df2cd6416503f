"""When training ends (diffusion/stopping.py, pipelines/train.py): the plateau rule against torch's own
ReduceLROnPlateau, a plateau run that is interrupted and resumed ending bit-identical to one that is not, the
best EMA weights kept (and really of the loss recorded for them), epochs, the summary in the checkpoint, and
the CLI's --epochs / --patience."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from interrupts import ctrl_c_during_step
from test_diffusion_pipeline import CFG
from typer.testing import CliRunner

from datagen.robot.model import default_robot
from diffusion.checkpoint import load_checkpoint, load_model
from diffusion.model import decoded
from diffusion.stopping import Plateau, end_step, plateau
from diffusion.trainer import Trainer
from pipelines.cli import app
from pipelines.train import train, val_batches

torch.set_num_threads(1)
ROBOT = default_robot()
# tol 0.99: no evaluation after the first improves, so with patience 1 the learning rate drops at the second
# evaluation (step 4) and the third (step 6) ends the run: every branch of the rule in 6 steps
FORCED = dataclasses.replace(CFG, steps=100, warmup=1, val_every=2, checkpoint_every=100, patience=1,
                             plateau_tol=0.99, lr_drops=1, lr_drop=0.3)


def quiet(_):
    pass


def reference_drops(vals, tol, patience, lr_drops):
    """Where torch.optim.lr_scheduler.ReduceLROnPlateau (threshold_mode rel) lowers the rate over ``vals``:
    its ``patience`` counts the bad evaluations it tolerates, ours the ones that make a plateau (one more)."""
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([p], lr=1.0)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="min", factor=0.5, patience=patience - 1,
                                                       threshold=tol, threshold_mode="rel")
    drops = []
    for i, v in enumerate(vals):
        before = opt.param_groups[0]["lr"]
        sched.step(v)
        if opt.param_groups[0]["lr"] < before:
            drops.append(i)
    return drops[:lr_drops + 1]


@pytest.mark.parametrize("seed", range(8))
def test_plateau_rule_matches_torch_reduce_lr_on_plateau(seed):
    rng = np.random.default_rng(seed)
    # a decaying loss with noise: improvements early, plateaus later
    n = int(rng.integers(40, 200))  # some end before the stop
    vals = (np.exp(-np.arange(n) / rng.uniform(10, 60)) + 0.05) * (1 + rng.normal(0, 0.02, n))
    tol, patience, lr_drops = rng.choice([0.0, 0.001, 0.01, 0.05]), int(rng.integers(1, 8)), int(rng.integers(0, 4))
    ref = reference_drops(vals.tolist(), tol, patience, lr_drops)
    p = plateau(vals.tolist(), tol, patience, lr_drops)
    assert list(p.drops) == ref[:lr_drops]
    assert p.converged == (len(ref) == lr_drops + 1)  # the plateau after the last drop is the stop
    # the best: the last evaluation (up to the stop) that improved on the best before it by more than tol
    best, bi = np.inf, None
    upto = ref[-1] if p.converged else len(vals) - 1
    for i, v in enumerate(vals[:upto + 1]):
        if v < best * (1 - tol):
            best, bi = v, i
    assert p.best == bi


def test_plateau_by_hand():
    assert plateau([], 0.01, 3, 1) == Plateau(None, 0, (), False)  # no evaluation: nothing decided
    p = plateau([1.0, 0.995, 0.98, 0.97, 0.96], 0.05, 2, 0)  # 0.995 .. 0.97: none 5 % below 1.0
    assert (p.best, p.converged, p.drops) == (0, True, ())
    p = plateau([1.0, 0.9, float("nan"), 0.8, 0.8], 0.01, 3, 1)  # NaN does not improve and does not stop
    assert (p.best, p.waiting, p.converged) == (3, 1, False)
    assert plateau([1.0, 1.0, 1.0], 0.0, 0, 0).converged is False  # patience 0: never
    assert end_step(100_000, 0, 10, 3) == 100_000 and end_step(100_000, 2, 10, 3) == 7 and end_step(5, 2, 10, 3) == 5


def state(path):
    return load_checkpoint(path, ROBOT.urdf_hash, map_location="cpu")


def test_an_interrupted_plateau_run_resumes_to_the_same_end(training_store, tmp_path, monkeypatch):
    straight, resumed = str(tmp_path / "a.pt"), str(tmp_path / "b.pt")
    logs = []
    h = train(training_store, straight, FORCED, device="cpu", progress=False, log=logs.append, workers=1)
    assert h["step"] == 6 and h["val_step"] == [2, 4, 6]
    assert h["training"] == {**h["training"], "stopped": "plateau", "steps": 6, "best_step": 2, "lr_drop_steps": [4]}
    assert "val loss plateaued at step 4: learning rate x 0.3 (1 of 1 drops)" in logs
    assert "the val loss plateaued" in logs[-1] and "the planners load the best EMA weights" in logs[-1]

    with ctrl_c_during_step(monkeypatch, 5), pytest.raises(KeyboardInterrupt):  # after the drop, before the stop
        train(training_store, resumed, FORCED, device="cpu", progress=False, log=quiet, workers=1)
    mid = state(resumed)
    assert mid["state"]["step"] == 5 and mid["training"]["stopped"] == "signal"
    assert mid["state"]["opt"]["param_groups"][0]["lr"] == pytest.approx(FORCED.lr * 0.3)  # the drop is saved
    logs = []
    h2 = train(training_store, resumed, FORCED, device="cpu", progress=False, log=logs.append, workers=1)
    a, b = state(straight), state(resumed)
    assert logs[:2] == [f"resuming {resumed} at step 5 of 100",
                        f"plateau bookkeeping: best val loss {a['training']['best_val_loss']:.3e} at step 2, 0 of 1 "
                        f"evaluations since without improvement, 1 of 1 learning-rate drops"]
    assert a["history"] == b["history"] and a["training"] == b["training"] == h2["training"]
    for part in ("net", "ema"):
        for k, v in a["state"][part].items():
            torch.testing.assert_close(b["state"][part][k], v, rtol=0, atol=0, msg=f"{part}.{k}")
    for k, v in a["state"]["best"]["ema"].items():
        torch.testing.assert_close(b["state"]["best"]["ema"][k], v, rtol=0, atol=0)
    assert a["state"]["opt"]["param_groups"][0]["lr"] == b["state"]["opt"]["param_groups"][0]["lr"]

    # done: a rerun trains nothing, even with a larger cap
    logs = []
    again = train(training_store, resumed, dataclasses.replace(FORCED, steps=200), device="cpu", progress=False,
                  log=logs.append)
    assert again["step"] == 6 and logs == [f"{resumed} is already trained: 6 steps (12.00 epochs), best val loss "
                                           f"{a['training']['best_val_loss']:.3e} at step 2: the val loss plateaued"]


def test_the_kept_weights_are_the_best_and_have_its_loss(training_store, tmp_path):
    out = str(tmp_path / "m.pt")
    train(training_store, out, FORCED, device="cpu", progress=False, log=quiet, workers=0)
    ck = state(out)
    best = ck["state"]["best"]
    assert best["step"] == ck["training"]["best_step"] == 2
    weights = load_model(out, ROBOT.urdf_hash, map_location="cpu")["weights"]  # what the planners load
    assert weights.keys() == best["ema"].keys()
    assert all(torch.equal(weights[k], best["ema"][k]) for k in weights)
    assert any(not torch.equal(weights[k], ck["state"]["ema"][k]) for k in weights)  # not the last ones
    # evaluated afresh, the kept weights have the val loss recorded at their step
    trainer = Trainer(FORCED, ROBOT, "cpu")
    trainer.ema.load_state_dict(best["ema"])
    val = [decoded(trainer.norm, FORCED.model, b) for b in val_batches(training_store, FORCED.val_samples,
                                                                      FORCED.batch)]
    i = ck["history"]["val_step"].index(2)
    assert trainer.eval_loss(val) == ck["history"]["val_loss"][i] == best["val_loss"]


def test_epochs_end_the_run_and_are_recorded(training_store, tmp_path):
    out, logs = str(tmp_path / "m.pt"), []
    cfg = dataclasses.replace(CFG, steps=10**6, epochs=3, patience=0, val_every=10**6, batch=3, warmup=1)
    h = train(training_store, out, cfg, device="cpu", progress=False, log=logs.append, workers=0)
    n = 4  # train samples of the test store
    assert h["step"] == -(-3 * n // 3) == 4 and h["training"]["stopped"] == "epochs"
    # the cosine ends at the epochs' last step (10 % of lr), not at the step cap
    assert state(out)["state"]["opt"]["param_groups"][0]["lr"] == pytest.approx(0.1 * cfg.lr, rel=1e-12)
    assert h["training"]["epochs"] == pytest.approx(3.0) and h["training"]["train_samples"] == n
    assert h["val_step"] == [4]  # the last model is validated
    assert "trained 4 steps (3.00 epochs), best val loss" in logs[-1] and "the epoch count was reached" in logs[-1]
    # more epochs resume it: the horizon grows, the config is otherwise the same
    h = train(training_store, out, dataclasses.replace(cfg, epochs=6), device="cpu", progress=False, log=quiet,
              workers=0)
    assert h["step"] == 8


def test_a_checkpoint_from_before_the_plateau_stop_resumes_as_the_fixed_step_run_it_was(training_store, tmp_path):
    out = str(tmp_path / "old.pt")
    fixed = dataclasses.replace(CFG, steps=2, patience=0)
    train(training_store, out, fixed, device="cpu", progress=False, log=quiet, workers=0)
    ck = torch.load(out, weights_only=True)
    for k in ("epochs", "patience", "plateau_tol", "lr_drops", "lr_drop"):
        del ck["train_config"][k]
    del ck["training"]
    torch.save(ck, out)
    with pytest.raises(ValueError, match="different config \\(patience differ\\)"):
        train(training_store, out, dataclasses.replace(fixed, steps=3, patience=10), device="cpu", progress=False,
              log=quiet, workers=0)
    assert train(training_store, out, dataclasses.replace(fixed, steps=3), device="cpu", progress=False, log=quiet,
                 workers=0)["step"] == 3


def test_cli_epochs_and_patience(training_store, tmp_path):
    runner = CliRunner()
    cfg = tmp_path / "c.yaml"
    cfg.write_text(json.dumps({**CFG.to_dict(), "val_every": 10**6}))
    base = ["train", "--dataset", training_store, "--config", str(cfg), "--device", "cpu", "--loader-workers", "0"]
    for args, message in [(["--epochs", "0"], "--epochs must be >= 1, got 0"),
                          (["--patience", "-1"], "--patience must be >= 0, got -1"),
                          (["--steps", "0"], "--steps must be >= 1, got 0")]:
        res = runner.invoke(app, [*base, "--out", str(tmp_path / "x.pt"), *args])
        lines = res.output.strip().splitlines()
        assert res.exit_code == 1 and len(lines) == 1 and message in lines[0], res.output
    res = runner.invoke(app, [*base, "--out", str(tmp_path / "e.pt"), "--epochs", "2"])
    assert res.exit_code == 0, res.output
    ck = state(str(tmp_path / "e.pt"))
    assert ck["train_config"]["patience"] == 0 and ck["training"]["stopped"] == "epochs"  # --epochs: all of them
    res = runner.invoke(app, [*base, "--out", str(tmp_path / "p.pt"), "--epochs", "2", "--patience", "4"])
    assert res.exit_code == 0, res.output
    assert state(str(tmp_path / "p.pt"))["train_config"]["patience"] == 4
    res = runner.invoke(app, ["train", "--help"])
    assert "--epochs" in res.output and "--patience" in res.output and "--steps 4000" not in res.output
