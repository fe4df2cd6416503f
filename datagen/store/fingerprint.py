"""A store's fingerprint: the hash a training checkpoint and a benchmark results folder record of the data
they were made from, so that resuming either on other data is refused."""

from __future__ import annotations

import hashlib
import json


def _digest(doc) -> str:
    """16 hex digits of the sha256 of ``doc`` as sorted-key JSON (non-JSON values by ``str``)."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def dataset_hash(path: str) -> str:
    """The fingerprint of the store at ``path`` (local or fsspec URL): 16 hex digits over its root attributes
    (generation config, seed, counts, robot) and every array's name, shape and dtype. Metadata only, so
    cheap on any size; it changes when the store is regenerated or an array is added or resized."""
    import zarr

    root = zarr.open_group(str(path), mode="r")
    arrays = sorted((name, list(a.shape), str(a.dtype)) for name, a in root.members(max_depth=None)
                    if isinstance(a, zarr.Array))
    return _digest({"attrs": dict(root.attrs), "arrays": arrays})


def attrs_hash(attrs: dict) -> str:
    """The hash of root attributes ``attrs`` alone: what training checkpoints recorded before they recorded
    :func:`dataset_hash`, still accepted when one of those resumes."""
    return _digest(attrs)
