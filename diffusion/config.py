"""Model and training sizes as dataclasses: the paper's model and a small default that trains on a CPU."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import yaml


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
        if self.image_size % self.patch:
            raise ValueError(f"image_size {self.image_size} must be a multiple of patch {self.patch}")
        if self.vit_dim % self.vit_heads:
            raise ValueError(f"vit_dim {self.vit_dim} must be a multiple of vit_heads {self.vit_heads}")
        if any(c % self.groups for c in self.unet_channels):
            raise ValueError(f"unet_channels {self.unet_channels} must be multiples of groups {self.groups}")


PAPER_MODEL = ModelConfig(image_size=256, patch=16, vit_dim=768, vit_layers=12, vit_heads=12,
                          unet_channels=(256, 512, 1024), groups=8, step_dim=256)


@dataclass(frozen=True)
class TrainConfig:
    """One training run. ``steps`` optimizer steps of ``batch`` samples; the default fits 30 min on 2 cores."""

    model: ModelConfig = field(default_factory=ModelConfig)
    steps: int = 5000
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
    val_samples: int = 256
    checkpoint_every: int = 500
    seed: int = 0
    threads: int = 1  # torch CPU threads; 1 avoids a 10x slowdown on shared cores

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> TrainConfig:
        d = dict(d)
        unknown = set(d) - {f.name for f in dataclasses.fields(TrainConfig)}
        if unknown:
            raise ValueError(f"unknown training config keys: {sorted(unknown)}")
        if "model" in d:
            d["model"] = model_from_dict(d["model"])
        return TrainConfig(**d)

    @staticmethod
    def from_yaml(path: str) -> TrainConfig:
        """Load a YAML file of TrainConfig fields (``model:`` a mapping of ModelConfig fields, or ``paper``)."""
        try:
            with open(path) as fh:
                d = yaml.safe_load(fh) or {}
        except FileNotFoundError:
            raise FileNotFoundError(f"training config not found: {path}") from None
        except yaml.YAMLError as e:
            raise ValueError(f"training config {path} is not valid YAML: {e}") from None
        if not isinstance(d, dict):
            raise ValueError(f"training config {path} must be a mapping of TrainConfig fields")
        if d.get("model") == "paper":
            d["model"] = dataclasses.asdict(PAPER_MODEL)
        return TrainConfig.from_dict(d)


def model_from_dict(d: dict) -> ModelConfig:
    """ModelConfig from a plain mapping (as stored in checkpoints); unknown keys are an error."""
    unknown = set(d) - {f.name for f in dataclasses.fields(ModelConfig)}
    if unknown:
        raise ValueError(f"unknown model config keys: {sorted(unknown)}")
    d = dict(d)
    if "unet_channels" in d:
        d["unet_channels"] = tuple(d["unet_channels"])
    return ModelConfig(**d)
