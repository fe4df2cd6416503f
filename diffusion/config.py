"""Model and training sizes as dataclasses: the paper's model and a small default that trains on a CPU."""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field

from datagen.runtime.yamlio import read_yaml


def _need(ok: bool, msg: str) -> None:
    if not ok:
        raise ValueError(msg)


def _floatish(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_types(obj, prefix: str = "") -> None:
    """One-line ValueError for a field of dataclass ``obj`` whose value is not of its annotated type
    (int, float, tuple[int, ...]) — YAML gives strings, bools and nulls where numbers were meant."""
    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)

    for name, tp in typing.get_type_hints(type(obj)).items():
        v = getattr(obj, name)
        if tp is int:
            _need(is_int(v), f"{prefix}{name} must be an integer, got {v!r}")
        elif tp is bool:
            _need(isinstance(v, bool), f"{prefix}{name} must be true or false, got {v!r}")
        elif tp is float:
            # YAML 1.1 reads 3e-4 (no dot) as a string: say how to write it
            text = isinstance(v, str) and _floatish(v)
            hint = " (YAML reads a number without a dot as text: write e.g. 3.0e-4)" if text else ""
            _need((is_int(v) or isinstance(v, float)) and math.isfinite(v), f"{prefix}{name} must be a finite number, "
                  f"got {v!r}{hint}")
        elif typing.get_origin(tp) is tuple:
            _need(isinstance(v, tuple) and len(v) > 0 and all(is_int(c) for c in v),
                  f"{prefix}{name} must be a non-empty list of integers, got {v!r}")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of the seeder (see ``docs/diffusion.md``).

    The depth image is back-projected at full resolution, then subsampled to ``image_size`` pixels a
    side and cut into ``patch`` x ``patch`` patches of base-frame points for the ViT.
    """

    image_size: int = 64
    patch: int = 8
    vit_dim: int = 96
    vit_layers: int = 3
    vit_heads: int = 4
    problem_dim: int = 64  # encoding of normalised start + goal pose (paper: 64)
    unet_channels: tuple[int, ...] = (48, 96, 192)
    kernel: int = 5
    groups: int = 8  # GroupNorm groups in the UNet
    step_dim: int = 128  # diffusion-step embedding (paper: 256)
    diffusion_steps: int = 100  # K of the DDPM (paper: 100)

    def __post_init__(self):
        _check_types(self, "model.")
        for name in ("image_size", "patch", "vit_dim", "vit_layers", "vit_heads", "problem_dim", "kernel",
                     "groups", "step_dim", "diffusion_steps"):
            _need(getattr(self, name) >= 1, f"model.{name} must be >= 1, got {getattr(self, name)}")
        _need(min(self.unet_channels) >= 1, f"model.unet_channels must be >= 1, got {self.unet_channels}")
        _need(len(self.unet_channels) <= 6, f"model.unet_channels has {len(self.unet_channels)} levels; at most 6 "
              "(the 32 waypoints halve at each level below the first)")
        _need(self.kernel % 2 == 1, f"model.kernel must be odd (same-length convolutions), got {self.kernel}")
        _need(self.image_size % self.patch == 0, f"image_size {self.image_size} must be a multiple of patch "
              f"{self.patch}")
        _need(self.vit_dim % self.vit_heads == 0, f"vit_dim {self.vit_dim} must be a multiple of vit_heads "
              f"{self.vit_heads}")
        _need(all(c % self.groups == 0 for c in self.unet_channels), f"unet_channels {self.unet_channels} must "
              f"be multiples of groups {self.groups}")


PAPER_MODEL = ModelConfig(image_size=256, patch=16, vit_dim=768, vit_layers=12, vit_heads=12,
                          unet_channels=(256, 512, 1024), groups=8, step_dim=256)


@dataclass(frozen=True)
class TrainConfig:
    """One training run of ``batch`` samples a step, until the first of: ``steps`` optimizer steps (a cap),
    ``epochs`` passes over the train split (when > 0), or a plateau of the validation loss (when
    ``patience`` > 0; see :mod:`diffusion.stopping`). The validation loss of the EMA model on the first
    ``val_samples`` val samples (fixed noise) is evaluated every ``val_every`` steps; a plateau is
    ``patience`` evaluations in a row without a relative improvement of ``plateau_tol``, the first
    ``lr_drops`` of which multiply the learning rate by ``lr_drop``. Learning rate: linear warm-up, then
    constant between drops with a plateau stop, or a cosine decay to 10 % at the last step without one.

    ``batch`` is the global batch: with N processes each takes ``batch / N`` samples a step, so a config means
    the same optimisation (batch, learning rate) however many processes train it.
    """

    model: ModelConfig = field(default_factory=ModelConfig)
    steps: int = 100_000  # a cap: the plateau stop ends a default run well before it
    epochs: int = 0  # passes over the train split, 0: not bounded by epochs
    patience: int = 10  # val evaluations without improvement that make a plateau; 0: no plateau stop
    plateau_tol: float = 0.01  # relative val-loss improvement that counts
    lr_drops: int = 2  # plateaus answered by a learning-rate drop before the one that stops
    lr_drop: float = 0.3  # learning-rate factor of each drop
    batch: int = 32
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup: int = 100  # linear learning-rate warm-up steps, then cosine decay to 10 %
    ema_decay: float = 0.995
    alpha: float = 4.0  # loss weight (1 + alpha * graph_planner), paper: 4
    joint_weight: float = 1.0  # joint-space MSE added to the FK loss (see diffusion/loss.py)
    reverse_p: float = 0.5  # probability of swapping start and goal (paper: half the time)
    points_per_link: int = 8  # surface samples per collision mesh for the FK loss
    shuffle_buffer: int = 1024
    val_every: int = 250
    val_samples: int = 1024  # a fixed subset: the plateau stop compares its losses
    checkpoint_every: int = 500
    seed: int = 0
    threads: int = 1  # torch CPU threads; 1 avoids a 10x slowdown on shared cores
    bf16: bool = True  # bf16 autocast of the network's forward pass on CUDA (the loss stays float32); no effect on CPU

    def __post_init__(self):
        # Checked here, not where used: a negative batch hangs the loader and a zero val_every divides
        # by zero only after the model is built.
        _need(isinstance(self.model, ModelConfig), f"model must be a mapping of model fields or paper, "
              f"got {self.model!r}")
        _check_types(self)
        for name in ("steps", "batch", "points_per_link", "val_every", "checkpoint_every", "threads"):
            _need(getattr(self, name) >= 1, f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("weight_decay", "warmup", "alpha", "joint_weight", "shuffle_buffer", "val_samples", "seed",
                     "epochs", "patience", "lr_drops"):
            _need(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        _need(self.lr > 0, f"lr must be > 0, got {self.lr}")
        _need(0 <= self.ema_decay < 1, f"ema_decay must be in [0, 1), got {self.ema_decay}")
        _need(0 <= self.reverse_p <= 1, f"reverse_p must be in [0, 1], got {self.reverse_p}")
        _need(0 <= self.plateau_tol < 1, f"plateau_tol must be in [0, 1), got {self.plateau_tol}")
        _need(0 < self.lr_drop <= 1, f"lr_drop must be in (0, 1], got {self.lr_drop}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> TrainConfig:
        d = dict(d)
        unknown = set(d) - {f.name for f in dataclasses.fields(TrainConfig)}
        if unknown:
            raise ValueError(f"unknown training config keys: {sorted(unknown)}")
        if isinstance(d.get("model"), dict):
            d["model"] = model_from_dict(d["model"])
        return TrainConfig(**d)

    @staticmethod
    def from_yaml(path: str) -> TrainConfig:
        """Load a YAML file of TrainConfig fields (``model:`` a mapping of ModelConfig fields, or ``paper``)."""
        try:
            d = read_yaml(path) or {}
        except FileNotFoundError:
            raise FileNotFoundError(f"training config not found: {path}") from None
        except UnicodeDecodeError:  # a ValueError too, but not read_yaml's: not text at all
            raise
        except ValueError as e:  # read_yaml's "<path> is not valid YAML at line N: ...": say which file it is
            raise ValueError(f"training config {e}") from None
        if not isinstance(d, dict):
            raise ValueError(f"training config {path} must be a mapping of TrainConfig fields")
        duplicate = _duplicate_key(path)
        if duplicate:  # YAML keeps the last silently: which one was meant is anyone's guess
            raise ValueError(f"training config {path}: key {duplicate[0]!r} given twice (lines {duplicate[1]} and "
                             f"{duplicate[2]}): keep one")
        if d.get("model") == "paper":
            d["model"] = dataclasses.asdict(PAPER_MODEL)
        return TrainConfig.from_dict(d)


# the values of fields added since a checkpoint was written, as such a run trained: to a fixed step count
FIELDS_BEFORE = {"epochs": 0, "patience": 0}


def _duplicate_key(path: str) -> tuple[str, int, int] | None:
    """The first key a mapping of the YAML file ``path`` holds twice, with both lines (1-based), or None."""
    import yaml

    with open(path) as fh:
        node = yaml.compose(fh, Loader=yaml.SafeLoader)
    todo = [node] if node is not None else []
    while todo:
        n = todo.pop()
        if isinstance(n, yaml.MappingNode):
            seen: dict[str, int] = {}
            for k, v in n.value:
                key = str(k.value)
                if isinstance(k, yaml.ScalarNode) and key in seen:
                    return key, seen[key], k.start_mark.line + 1
                seen[key] = k.start_mark.line + 1
                todo.append(v)
        elif isinstance(n, yaml.SequenceNode):
            todo.extend(n.value)
    return None


def model_from_dict(d: dict) -> ModelConfig:
    """ModelConfig from a plain mapping (as stored in checkpoints); unknown keys are an error."""
    unknown = set(d) - {f.name for f in dataclasses.fields(ModelConfig)}
    if unknown:
        raise ValueError(f"unknown model config keys: {sorted(unknown)}")
    d = dict(d)
    if isinstance(d.get("unet_channels"), list):
        d["unet_channels"] = tuple(d["unet_channels"])
    return ModelConfig(**d)
