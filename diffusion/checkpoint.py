"""Checkpoint files: weights, optimizer state and everything needed to trust them again.

A checkpoint stores its training config (with the model config), the normalisation, the hash of the
dataset it was trained on, the robot's URDF hash, the package version and the loss history. Loading
refuses a file of another format, robot or package version, with a one-line reason.

Everything is stored as tensors and plain data (dict, list, tuple, str, int, float, bool, None), so a
checkpoint loads with ``torch.load(weights_only=True)``: a file a user hands over can hold no object
whose unpickling runs code, and one that tries is refused unread.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle

import torch

from datagen import package_version

FORMAT = "seeder-diffusion-checkpoint"
FORMAT_VERSION = 1
# what every checkpoint holds, checked before any field is read
REQUIRED = frozenset({"format", "format_version", "package_version", "train_config", "normalisation",
                      "dataset_hash", "urdf_hash", "state", "history"})
STATE = frozenset({"net", "ema", "opt", "lr_sched", "step"})  # keys of ``state`` (see Trainer.state)


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or does not match what loads it."""


def dataset_hash(attrs: dict) -> str:
    """Stable hash of a dataset's root attributes (generation config, seed, counts, robot)."""
    return hashlib.sha256(json.dumps(attrs, sort_keys=True, default=str).encode()).hexdigest()[:16]


def save_checkpoint(path: str, payload: dict) -> None:
    """Write ``payload`` (state dicts and metadata) atomically: temp file + rename."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    torch.save({"format": FORMAT, "format_version": FORMAT_VERSION, "package_version": package_version(),
                **payload}, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str, urdf_hash: str, map_location: str | torch.device | None = None) -> dict:
    """Read a checkpoint onto ``map_location`` (CPU when CUDA is absent) and check its provenance."""
    if not os.path.exists(path):
        raise CheckpointError(f"checkpoint not found: {path} (train one with `seeder-data train`)")
    if map_location is None:
        map_location = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        with open(path, "rb") as f:
            zipped = f.read(4) == b"PK\x03\x04"  # torch.save writes a zip archive
        if not zipped:
            raise CheckpointError(f"{path} is not a seeder checkpoint (not a torch zip archive)")
        # weights_only: the unpickler builds tensors and plain containers only, so a file holding any
        # other object is refused before anything in it runs (a full unpickle can call any function).
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except CheckpointError:
        raise
    except pickle.UnpicklingError:
        raise CheckpointError(f"{path} is not a seeder checkpoint: it holds more than tensors and plain data; "
                              f"nothing in it was run") from None
    except Exception as e:  # torch raises several types for truncated or foreign files
        raise CheckpointError(f"checkpoint {path} is not readable: {type(e).__name__}: {e}") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a seeder checkpoint (no format {FORMAT!r})")
    missing = sorted(REQUIRED - set(ck))
    if not missing:
        state = ck["state"] if isinstance(ck["state"], dict) else {}
        missing = [f"state.{k}" for k in sorted(STATE - set(state))]
    if missing:
        raise CheckpointError(f"{path} is not a seeder checkpoint (it lacks {', '.join(missing)})")
    if ck["format_version"] != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format {ck['format_version']}, this package reads "
                              f"{FORMAT_VERSION}")
    mine, theirs = package_version(), str(ck["package_version"])
    if mine.split(".")[:2] != theirs.split(".")[:2]:
        raise CheckpointError(f"{path} was written by seeder {theirs}, this is seeder {mine}: retrain it")
    if ck["urdf_hash"] != urdf_hash:
        raise CheckpointError(f"{path} was trained for another robot (URDF hash {ck['urdf_hash'][:12]} "
                              f"!= {urdf_hash[:12]})")
    return ck
