"""Hostile user configs (issue #16): every bad training or run setting is one ``error:`` line and exit 1,
before any work starts — never a hang, a traceback or a silent no-op."""

import pytest
import yaml
from typer.testing import CliRunner

from pipelines.cli import app

BAD_TRAIN = [  # YAML body, the message's start
    ("batch: -4", "batch must be >= 1"),
    ("steps: -5", "steps must be >= 1"),
    ("steps: 0", "steps must be >= 1"),
    ("val_every: 0", "val_every must be >= 1"),
    ("checkpoint_every: 0", "checkpoint_every must be >= 1"),
    ("threads: 0", "threads must be >= 1"),
    ("points_per_link: 0", "points_per_link must be >= 1"),
    ("warmup: -1", "warmup must be >= 0"),
    ("shuffle_buffer: -1", "shuffle_buffer must be >= 0"),
    ("val_samples: -1", "val_samples must be >= 0"),
    ("seed: -1", "seed must be >= 0"),
    ("alpha: -1", "alpha must be >= 0"),
    ("joint_weight: -0.5", "joint_weight must be >= 0"),
    ("weight_decay: -1.0e-4", "weight_decay must be >= 0"),
    ("lr: 3e-4", "write e.g. 3.0e-4"),
    ("lr: 0", "lr must be > 0"),
    ("lr: .nan", "lr must be a finite number"),
    ("lr: .inf", "lr must be a finite number"),
    ("ema_decay: 1.0", "ema_decay must be in [0, 1)"),
    ("reverse_p: 1.5", "reverse_p must be in [0, 1]"),
    ("batch: abc", "batch must be an integer"),
    ("batch: 2.5", "batch must be an integer"),
    ("steps: true", "steps must be an integer"),
    ("lr: fast", "lr must be a finite number"),
    ("steps:", "steps must be an integer"),
    ("model: 5", "model must be a mapping"),
    ("model: [1, 2]", "model must be a mapping"),
    ("model: {patch: 0}", "model.patch must be >= 1"),
    ("model: {vit_heads: 0}", "model.vit_heads must be >= 1"),
    ("model: {groups: 0}", "model.groups must be >= 1"),
    ("model: {kernel: 4}", "model.kernel must be odd"),
    ("model: {diffusion_steps: 0}", "model.diffusion_steps must be >= 1"),
    ("model: {unet_channels: 48}", "model.unet_channels must be a non-empty list"),
    ("model: {unet_channels: []}", "model.unet_channels must be a non-empty list"),
    ("model: {unet_channels: [8, -8]}", "model.unet_channels must be >= 1"),
    ("model: {unet_channels: [8, 8, 8, 8, 8, 8, 8]}", "model.unet_channels has 7 levels"),
    ("model: {image_size: x}", "model.image_size must be an integer"),
    ("model: {wdith: 3}", "unknown model config keys"),
    ("stpes: 3", "unknown training config keys"),
    ("- 1", "must be a mapping"),
]


@pytest.mark.parametrize("body,msg", BAD_TRAIN, ids=[b for b, _ in BAD_TRAIN])
def test_bad_training_config_is_one_error_line(tmp_path, body, msg):
    cfg = tmp_path / "train.yaml"
    cfg.write_text(body + "\n")
    # The dataset need not exist: the config is refused before it is opened.
    res = CliRunner().invoke(app, ["train", "--dataset", str(tmp_path / "none.zarr"), "--out",
                                   str(tmp_path / "m.pt"), "--config", str(cfg), "--device", "cpu"])
    lines = res.output.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: "), res.output
    assert msg in lines[0]


@pytest.mark.parametrize("steps", ["-5", "0"])
def test_bad_steps_flag_is_one_error_line(tmp_path, steps):
    res = CliRunner().invoke(app, ["train", "--dataset", str(tmp_path / "none.zarr"), "--out",
                                   str(tmp_path / "m.pt"), "--steps", steps, "--device", "cpu"])
    assert res.exit_code == 1 and res.output.strip() == f"error: --steps must be >= 1, got {steps}"


# ------------------------------------------------- seeder-data run on an existing work folder
TINY_RUN = """\
scenes: {count: 1, batch_size: 1, kinds: [tabletop]}
problems: {n: 1}
solve: {use_graph: false, isolate: false, expert: {attempts: 1, n_seeds: 4, optimizer: {iterations: 15}}}
render: {resolution: 24}
scheduler: inline
"""


def _run(*args):
    res = CliRunner().invoke(app, ["run", "--quiet", *map(str, args)])
    return res.exit_code, res.output.strip().splitlines()


def test_run_on_an_existing_work_folder_without_config_uses_the_saved_one(tmp_path, monkeypatch):
    import pipelines.execution
    from pipelines.config import from_dict, override, save_config

    work = tmp_path / "w"
    work.mkdir()
    saved = override(from_dict(yaml.safe_load(TINY_RUN)), seed=3, out=str(tmp_path / "a.zarr"))
    save_config(saved, str(work / "config.yaml"))
    seen = []

    def stand_in(cfg, overwrite=False, show_progress=True):  # records what would be computed
        seen.append(cfg)
        return [], {"scenes": 1, "problems": 3, "views": 1}

    monkeypatch.setattr(pipelines.execution, "run_pipeline", stand_in)
    code, lines = _run("--work", work, "--out", tmp_path / "b.zarr", "--scenes", 4)
    assert code == 0, lines
    assert seen == [override(saved, out=str(tmp_path / "b.zarr"), work=str(work), **{"scenes.count": 4})]
    code, lines = _run("--work", work, "--seed", 4)  # other data than the folder's: refused, nothing run
    assert code == 1 and lines == [f"error: work folder {work} was made with other settings (seed differ); "
                                   "use a new --work, or --overwrite to recompute it with these"]
    assert len(seen) == 1
    code, lines = _run("--work", work, "--seed", 4, "--overwrite")
    assert code == 0 and seen[-1].seed == 4 and seen[-1].render.resolution == 24


def test_run_refuses_a_config_that_differs_from_its_work_folder(tmp_path):
    tiny = tmp_path / "tiny.yaml"
    tiny.write_text(TINY_RUN)
    work = tmp_path / "w"
    code, lines = _run("--config", tiny, "--work", work, "--out", tmp_path / "a.zarr")
    assert code == 0, lines
    for extra in ([], ["--config", tiny]):  # the folder's own settings, saved or given again: reused as is
        code, lines = _run("--work", work, "--out", tmp_path / f"b{len(extra)}.zarr", *extra)
        assert code == 0 and not any(line.startswith("recomputed") for line in lines), lines
    saved = (work / "config.yaml").read_text()
    other = tmp_path / "other.yaml"
    other.write_text(TINY_RUN.replace("n: 1", "n: 2").replace("resolution: 24", "resolution: 32"))
    code, lines = _run("--config", other, "--work", work, "--out", tmp_path / "c.zarr")
    assert code == 1 and len(lines) == 1, lines
    assert "(problems.n, render.resolution differ)" in lines[0] and "--overwrite" in lines[0]
    assert not (tmp_path / "c.zarr").exists() and (work / "config.yaml").read_text() == saved  # untouched
