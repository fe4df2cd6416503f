"""The work folder's batch files: which scenes a batch holds, where its file lies, the checksum and
settings fingerprint it carries, and the per-stage random streams.

A batch file carries a checksum of its arrays and a fingerprint of the settings that made it;
:func:`batch_status` tells apart done, missing, corrupt (truncated, checksum mismatch) and stale
(other code or settings) outputs. Every random choice of a stage comes from :func:`stage_rng`, keyed by
(stage, scene index[, problem]) under the root seed, never by worker, batch size or order.
"""

from __future__ import annotations

import hashlib
import os
import zipfile

import numpy as np

from pipelines.config import RunConfig, stage_fingerprint

STAGES = ("scenes", "problems", "solve", "render")
STAGE_KEYS = {name: i for i, name in enumerate(STAGES)}


class BatchInvalid(Exception):
    """A batch file that exists but cannot be used (the message says why)."""


def n_batches(cfg: RunConfig) -> int:
    return -(-cfg.scenes.count // cfg.scenes.batch_size)


def batch_scenes(cfg: RunConfig, b: int) -> range:
    """Global scene indices of batch ``b``."""
    lo = b * cfg.scenes.batch_size
    return range(lo, min(lo + cfg.scenes.batch_size, cfg.scenes.count))


def scene_kind(cfg: RunConfig, index: int) -> str:
    return cfg.scenes.kinds[index % len(cfg.scenes.kinds)]


def stage_rng(cfg: RunConfig, stage: str, *key: int) -> np.random.Generator:
    """The generator of ``stage`` for ``key`` (scene index, problem...) under the root seed."""
    return np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(STAGE_KEYS[stage], *key)))


def batch_path(work: str, stage: str, b: int) -> str:
    return os.path.join(work, stage, f"batch_{b:05d}.npz")


def batch_fingerprint(cfg: RunConfig, stage: str, b: int) -> str:
    r = batch_scenes(cfg, b)
    return f"{stage_fingerprint(cfg, stage)}:{r.start}-{r.stop}"


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_batch(path: str, arrays: dict[str, np.ndarray], fingerprint: str, cpu_seconds: float = 0.0) -> None:
    """Write atomically: a temporary file in the same folder, fsync, then rename over ``path``.
    ``cpu_seconds``: what computing it cost (a measurement beside the checksummed arrays)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    meta = {"__checksum__": np.array(_checksum(arrays)), "__fingerprint__": np.array(fingerprint),
            "__cpu_seconds__": np.array(float(cpu_seconds))}
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays, **meta)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_batch(path: str, fingerprint: str | None = None, names: tuple[str, ...] | None = None
               ) -> dict[str, np.ndarray]:
    """The arrays of a batch file, checksummed; raises FileNotFoundError or :class:`BatchInvalid`. With
    ``names``, only those arrays (and ``__cpu_seconds__`` where recorded), read alone: npz members load
    lazily, so a count pass skips the depth images; the fingerprint and each member's zip CRC are
    checked, the full checksum is left to whoever reads the whole batch."""
    if not os.path.exists(path):
        raise FileNotFoundError(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if names is not None:
                if fingerprint is not None and str(z["__fingerprint__"]) != fingerprint:
                    raise BatchInvalid("made with other code or settings")
                return {k: z[k] for k in (*names, "__cpu_seconds__") if k in names or k in z.files}
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise BatchInvalid(f"unreadable ({type(e).__name__}: {e})") from None
    checksum, fp = arrays.pop("__checksum__", None), arrays.pop("__fingerprint__", None)
    arrays.pop("__cpu_seconds__", None)
    if checksum is None or str(checksum) != _checksum(arrays):
        raise BatchInvalid("checksum mismatch")
    if fingerprint is not None and str(fp) != fingerprint:
        raise BatchInvalid("made with other code or settings")
    return arrays


def batch_cpu_seconds(cfg: RunConfig, stage: str, b: int) -> float:
    """The CPU seconds a finished batch cost its worker (and the worker's solver child); 0 if unrecorded."""
    with np.load(batch_path(cfg.work_dir, stage, b), allow_pickle=False) as z:
        return float(z["__cpu_seconds__"]) if "__cpu_seconds__" in z.files else 0.0


def batch_status(cfg: RunConfig, stage: str, b: int) -> str:
    """``'ok'``, ``'missing'`` or the reason the existing file is unusable."""
    try:
        read_batch(batch_path(cfg.work_dir, stage, b), batch_fingerprint(cfg, stage, b))
        return "ok"
    except FileNotFoundError:
        return "missing"
    except BatchInvalid as e:
        return str(e)


def existing_batch(cfg: RunConfig, stage: str, b: int) -> str:
    """The path of batch ``b`` of ``stage``, or a one-line FileNotFoundError saying which stage to run."""
    path = batch_path(cfg.work_dir, stage, b)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path} missing: run the {stage} stage first")
    return path


def load(cfg: RunConfig, stage: str, b: int, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """A finished batch of an earlier stage, or only its arrays ``names`` (as :func:`read_batch`); a
    one-line error if it is missing or invalid."""
    path = existing_batch(cfg, stage, b)
    try:
        return read_batch(path, batch_fingerprint(cfg, stage, b), names)
    except BatchInvalid as e:
        raise BatchInvalid(f"{path}: {e}; rerun the {stage} stage") from None
