"""Checkpoint files: weights, optimizer state and everything needed to trust them again.

Two kinds of file. A *training checkpoint* (``seeder-data train --out``) holds the resume state: weights,
EMA weights, optimizer, learning-rate schedule, step and loader position, the EMA weights of the lowest
validation loss (``state.best``, with their step and loss; see :mod:`diffusion.stopping`) and a summary of
the run (``training``: steps, epochs, best val loss, why it stopped), plus its training config, the
normalisation, the hash of the dataset it was trained on
(:func:`datagen.store.fingerprint.dataset_hash`), the robot's URDF hash, the package version and
the loss history. A *model export* (``seeder-data export-model``) holds what inference needs: the best EMA
weights (the last ones when the run validated nothing), the model config and the normalisation (and the
same provenance hashes). The planners load
either; training resumes only from a checkpoint. Loading refuses a file of another format, robot or
package version, with a one-line reason.

Everything is stored as tensors and plain data (dict, list, tuple, str, int, float, bool, None), so both
load with ``torch.load(weights_only=True)``: a file a user hands over can hold no object whose unpickling
runs code, and one that tries is refused unread.
"""

from __future__ import annotations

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
# ``state.loader`` (the loader position, see diffusion.data.LoaderPosition) is optional: checkpoints written
# before it existed resume with the data at a fresh epoch. So are ``state.best`` and ``training`` (a run
# without validation has no best; checkpoints written before them have neither).
EXPORT_FORMAT = "seeder-diffusion-model"
EXPORT_FORMAT_VERSION = 1
EXPORT_REQUIRED = frozenset({"format", "format_version", "package_version", "model_config", "normalisation",
                             "dataset_hash", "urdf_hash", "weights"})


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or does not match what loads it."""


def _read(path: str, map_location) -> dict:
    """The file's contents, read weights-only; a one-line CheckpointError for anything else."""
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
    if not isinstance(ck, dict) or ck.get("format") not in (FORMAT, EXPORT_FORMAT):
        raise CheckpointError(f"{path} is not a seeder checkpoint (no format {FORMAT!r})")
    return ck


def _check(path: str, ck: dict, urdf_hash: str) -> dict:
    """Fields, format version, package version and robot of a file :func:`_read` returned."""
    export = ck["format"] == EXPORT_FORMAT
    missing = sorted((EXPORT_REQUIRED if export else REQUIRED) - set(ck))
    if not missing and not export:
        state = ck["state"] if isinstance(ck["state"], dict) else {}
        missing = [f"state.{k}" for k in sorted(STATE - set(state))]
    if missing:
        raise CheckpointError(f"{path} is not a seeder checkpoint (it lacks {', '.join(missing)})")
    version = EXPORT_FORMAT_VERSION if export else FORMAT_VERSION
    if ck["format_version"] != version:
        raise CheckpointError(f"{path} has {'model export' if export else 'checkpoint'} format "
                              f"{ck['format_version']}, this package reads {version}")
    mine, theirs = package_version(), str(ck["package_version"])
    if mine.split(".")[:2] != theirs.split(".")[:2]:
        raise CheckpointError(f"{path} was written by seeder {theirs}, this is seeder {mine}: retrain it")
    if ck["urdf_hash"] != urdf_hash:
        raise CheckpointError(f"{path} was trained for another robot (URDF hash {ck['urdf_hash'][:12]} "
                              f"!= {urdf_hash[:12]})")
    return ck


def load_checkpoint(path: str, urdf_hash: str, map_location: str | torch.device | None = None) -> dict:
    """Read a training checkpoint onto ``map_location`` (CPU when CUDA is absent) and check its provenance."""
    ck = _read(path, map_location)
    if ck["format"] == EXPORT_FORMAT:
        raise CheckpointError(f"{path} is a model export (EMA weights only), not a training checkpoint: it "
                              f"cannot be resumed; train into another --out, or pass --overwrite to start over")
    return _check(path, ck, urdf_hash)


def load_model(path: str, urdf_hash: str, map_location: str | torch.device | None = None) -> dict:
    """What inference needs from a training checkpoint or a model export, checked:
    ``{model_config (dict), normalisation (dict), weights (EMA state dict), dataset_hash}``; of a training
    checkpoint, the weights are the best EMA weights (lowest val loss) where it holds them."""
    ck = _check(path, _read(path, map_location), urdf_hash)
    if ck["format"] == EXPORT_FORMAT:
        return {k: ck[k] for k in ("model_config", "normalisation", "weights", "dataset_hash")}
    cfg = ck["train_config"]
    if not isinstance(cfg, dict) or not isinstance(cfg.get("model"), dict):
        raise CheckpointError(f"{path}: its train_config holds no model config")
    best = ck["state"].get("best")
    weights = best["ema"] if isinstance(best, dict) and "ema" in best else ck["state"]["ema"]
    return {"model_config": cfg["model"], "normalisation": ck["normalisation"], "weights": weights,
            "dataset_hash": ck["dataset_hash"]}


def export_model(checkpoint: str, out: str, urdf_hash: str) -> dict:
    """Write the inference export of training ``checkpoint`` to ``out`` (atomically); returns what it holds."""
    model = load_model(checkpoint, urdf_hash, map_location="cpu")
    payload = {"format": EXPORT_FORMAT, "format_version": EXPORT_FORMAT_VERSION, "package_version": package_version(),
               "urdf_hash": urdf_hash, **model}
    _write(out, payload)
    return payload


def save_checkpoint(path: str, payload: dict) -> None:
    """Write training ``payload`` (state dicts and metadata) atomically."""
    _write(path, {"format": FORMAT, "format_version": FORMAT_VERSION, "package_version": package_version(),
                  **payload})


def _write(path: str, payload: dict) -> None:
    """torch.save to a temp file beside ``path``, then rename: a reader never sees half a file."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    torch.save(payload, tmp)
    os.replace(tmp, path)
