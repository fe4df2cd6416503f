"""The pipeline's configuration: typed, frozen dataclasses with defaults, loadable from YAML.

Loading is strict — an unknown key, a wrong type or a value out of range is a :class:`ConfigError`
with a one-line message naming the key — because a silently ignored typo costs a cluster-day.
``stage_fingerprint`` hashes what a stage's output depends on, so a work folder made with other
code or settings is recomputed rather than reused.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import types
import typing
from dataclasses import dataclass, field

from datagen import package_version
from datagen.store.dataset import Layout
from datagen.world.scene import KINDS


class ConfigError(ValueError):
    """A configuration that does not parse or does not make sense (one-line message)."""


@dataclass(frozen=True)
class ScenesConfig:
    """``count`` scenes; scene i has kind ``kinds[i % len(kinds)]``; ``batch_size`` scenes per batch."""

    count: int = 60
    kinds: tuple[str, ...] = KINDS
    batch_size: int = 2


@dataclass(frozen=True)
class ProblemsConfig:
    """The paper's augmentation: 3N problems per scene (``n`` = N)."""

    n: int = 5


@dataclass(frozen=True)
class SolveConfig:
    """``expert``: overrides of ``datagen.planning.expert.ExpertConfig`` fields; ``use_graph``: BIT* fallback;
    ``isolate``: solve in a child process so a native crash loses one problem, not the batch."""

    expert: dict = field(default_factory=dict)
    use_graph: bool = True
    isolate: bool = True


@dataclass(frozen=True)
class RenderConfig:
    """Depth views: ``resolution`` pixels square, up to ``max_views`` kept per scene, visibility ``tol`` [m]."""

    resolution: int = 256
    max_views: int = 4
    tol: float = 0.01


@dataclass(frozen=True)
class RunConfig:
    """Everything ``seeder-data run`` needs. ``work`` defaults to ``<out without .zarr>.work``;
    ``scheduler``: None = a local dask cluster of ``workers`` processes, ``tcp://host:port`` = that
    cluster, ``inline`` = this process (debugging)."""

    seed: int = 0
    out: str = "data/dataset.zarr"
    work: str | None = None
    workers: int = 2
    scheduler: str | None = None
    scenes: ScenesConfig = field(default_factory=ScenesConfig)
    problems: ProblemsConfig = field(default_factory=ProblemsConfig)
    solve: SolveConfig = field(default_factory=SolveConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    pack: Layout = field(default_factory=Layout)  # the zarr layout, as the writer takes it

    @property
    def work_dir(self) -> str:
        if self.work:
            return self.work
        base = self.out[:-5] if self.out.endswith(".zarr") else self.out
        return base + ".work"


# Settings that say how to run, not what to make: excluded from fingerprints.
EXECUTION_KEYS = ("out", "work", "workers", "scheduler")
STAGE_SECTIONS = {"scenes": ("scenes",), "problems": ("scenes", "problems"),
                  "solve": ("scenes", "problems", "solve"), "render": ("scenes", "problems", "solve", "render")}


def _check(cfg: RunConfig) -> RunConfig:
    def need(ok: bool, msg: str):
        if not ok:
            raise ConfigError(msg)

    need(cfg.scenes.count >= 1, f"scenes.count must be >= 1, got {cfg.scenes.count}")
    need(cfg.scenes.batch_size >= 1, f"scenes.batch_size must be >= 1, got {cfg.scenes.batch_size}")
    need(len(cfg.scenes.kinds) >= 1, "scenes.kinds is empty")
    bad = [k for k in cfg.scenes.kinds if k not in KINDS]
    need(not bad, f"unknown scene kind(s) {', '.join(bad)}; expected some of {', '.join(KINDS)}")
    need(cfg.problems.n >= 1, f"problems.n must be >= 1, got {cfg.problems.n}")
    need(cfg.workers >= 1, f"workers must be >= 1, got {cfg.workers}")
    need(cfg.seed >= 0, f"seed must be >= 0, got {cfg.seed}")
    need(16 <= cfg.render.resolution <= 4096, f"render.resolution must be in [16, 4096], got {cfg.render.resolution}")
    need(1 <= cfg.render.max_views <= 12, f"render.max_views must be in [1, 12], got {cfg.render.max_views}")
    need(cfg.render.tol >= 0, f"render.tol must be >= 0, got {cfg.render.tol}")
    p = cfg.pack
    for name in ("chunk_rows", "shard_rows", "view_chunk_rows", "view_shard_rows"):
        need(getattr(p, name) >= 1, f"pack.{name} must be >= 1, got {getattr(p, name)}")
    need(p.shard_rows % p.chunk_rows == 0, "pack.shard_rows must be a multiple of pack.chunk_rows")
    need(p.view_shard_rows % p.view_chunk_rows == 0, "pack.view_shard_rows must be a multiple of view_chunk_rows")
    need(1 <= p.clevel <= 9, f"pack.clevel must be in [1, 9], got {p.clevel}")
    sched = cfg.scheduler
    need(sched in (None, "inline") or sched.startswith("tcp://"),
         f"scheduler must be tcp://host:port or inline, got {sched!r}")
    expert_config(cfg)  # unknown or mistyped expert keys fail here, before any work starts
    return cfg


def expert_config(cfg: RunConfig):
    """``datagen.planning.expert.ExpertConfig`` with the overrides of ``solve.expert`` (nested sections allowed)."""
    from datagen.planning.expert import ExpertConfig

    return _build(ExpertConfig, cfg.solve.expert, "solve.expert.")


def _coerce(value, tp, key: str):
    """``value`` (parsed YAML) as type ``tp`` or a ConfigError naming ``key``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        return _coerce(value, next(a for a in args if a is not type(None)), key)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a mapping, got {type(value).__name__}")
        return _build(tp, value, key + ".")
    if origin is tuple:
        elem = typing.get_args(tp)[0]
        if isinstance(value, str) and elem is str:
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        return tuple(_coerce(v, elem, f"{key}[{i}]") for i, v in enumerate(value))
    if tp is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type {tp}")


def _build(cls, data: dict, prefix: str = ""):
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for k in data:
        if k not in names:
            raise ConfigError(f"unknown key {prefix}{k} (known: {', '.join(names)})")
    return cls(**{k: _coerce(v, hints[k], prefix + k) for k, v in data.items()})


def from_dict(data: dict) -> RunConfig:
    """A checked RunConfig from nested plain data (as YAML gives)."""
    if not isinstance(data, dict):
        raise ConfigError(f"a config must be a mapping at the top level, got {type(data).__name__}")
    return _check(_build(RunConfig, data))


def load_config(path: str) -> RunConfig:
    """Parse and check a YAML file."""
    from datagen.runtime.yamlio import read_yaml

    if not os.path.isfile(path):
        raise ConfigError(f"config file not found: {path}")
    try:
        data = read_yaml(path)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return from_dict(data or {})


def to_dict(cfg) -> dict:
    """Plain nested data (JSON/YAML-safe; tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def override(cfg: RunConfig, **changes) -> RunConfig:
    """``cfg`` with dotted keys replaced (``override(cfg, **{"scenes.count": 4})``); None = keep; checked."""
    data = to_dict(cfg)
    for key, value in changes.items():
        if value is None:
            continue
        *path, last = key.split(".")
        node = data
        for p in path:
            node = node[p]
        node[last] = list(value) if isinstance(value, tuple) else value
    return from_dict(data)


def save_config(cfg: RunConfig, path: str) -> None:
    import yaml

    with open(path, "w") as fh:
        yaml.safe_dump(to_dict(cfg), fh, sort_keys=False)


def stage_fingerprint(cfg: RunConfig, stage: str) -> str:
    """Hash of what ``stage``'s outputs depend on: seed, package version, the code that computes them, and
    its and earlier stages' sections."""
    data = to_dict(cfg)
    relevant = {"seed": data["seed"], "package": package_version(), "code": code_hash(),
                **{s: data[s] for s in STAGE_SECTIONS[stage]}}
    relevant["scenes"].pop("count")  # a batch's scene range is hashed with it; a longer run reuses batches
    return hashlib.sha256(json.dumps(relevant, sort_keys=True).encode()).hexdigest()[:16]


def work_config(work: str, new: bool = False, **changes) -> RunConfig:
    """The config saved in work folder ``work`` with ``changes`` applied; with ``new``, defaults
    where the folder has none yet (the first stage), else a missing config is an error."""
    path = os.path.join(work, "config.yaml")
    if not new and not os.path.exists(path):
        raise ConfigError(f"{work} is not a work folder (no config.yaml): start with seeder-data scenes or run")
    cfg = load_config(path) if os.path.exists(path) else RunConfig()
    return override(cfg, work=work, **changes)


def _leaves(data: dict, prefix: str = "") -> dict:
    """``{dotted key: value}`` of nested mappings."""
    out = {}
    for k, v in data.items():
        out.update(_leaves(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {prefix + k: v})
    return out


def data_differences(a: RunConfig, b: RunConfig) -> list[str]:
    """Dotted keys where ``a`` and ``b`` would make different data: not how to run (``EXECUTION_KEYS``),
    nor ``scenes.count`` (a longer run extends a work folder)."""
    la, lb = _leaves(to_dict(a)), _leaves(to_dict(b))
    skip = {*EXECUTION_KEYS, "scenes.count"}
    return sorted(k for k in la.keys() | lb.keys() if k not in skip and la.get(k) != lb.get(k))


def run_config(path: str | None, overwrite: bool = False, **changes) -> RunConfig:
    """The config of ``seeder-data run``: the YAML at ``path`` (else defaults) with dotted ``changes``.
    Where its work folder already holds a config and no ``path`` is given, that saved config is the base
    instead, so resuming a folder never silently recomputes it with defaults; settings that would make
    other data than the folder's are a ConfigError unless ``overwrite``."""
    cfg = override(load_config(path) if path else RunConfig(), **changes)
    saved_path = os.path.join(cfg.work_dir, "config.yaml")
    if not os.path.isfile(saved_path):
        return cfg
    try:
        saved = load_config(saved_path)
    except ConfigError as e:
        if overwrite:
            return cfg
        raise ConfigError(f"{saved_path}: {e}; use a new --work, or --overwrite to recompute it") from None
    if path is None:
        cfg = override(saved, **{**changes, "work": cfg.work_dir})
    differ = data_differences(saved, cfg)
    if differ and not overwrite:
        raise ConfigError(f"work folder {cfg.work_dir} was made with other settings ({', '.join(differ)} "
                          f"differ); use a new --work, or --overwrite to recompute it with these")
    return cfg


# The code that computes stage outputs (with the packages' data files: sphere model, collision pairs).
# Of pipelines only the stage modules: an edit to pack, the CLI or the executor must not turn a large
# work folder stale (tests/test_pipeline.py checks the stages import no other pipelines module).
STAGE_CODE = ("datagen", "render", "pipelines/stages.py", "pipelines/batches.py", "pipelines/encoding.py",
              "pipelines/config.py")


def source_hash(roots: list[str]) -> str:
    """sha256 over every file under ``roots`` (folders or single files) but caches (relative path and
    bytes, in sorted order)."""
    h = hashlib.sha256()
    for root in roots:
        files = [root] if os.path.isfile(root) else []
        for d, dirs, names in os.walk(root):
            dirs[:] = sorted(x for x in dirs if x != "__pycache__")
            files += [os.path.join(d, n) for n in names if not n.endswith((".pyc", ".pyo"))]
        for f in sorted(files):
            h.update(os.path.relpath(f, os.path.dirname(root)).encode() + b"\0")
            with open(f, "rb") as fh:
                h.update(fh.read() + b"\0")
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def code_hash() -> str:
    """:func:`source_hash` of the installed stage code: a work folder made by other code is recomputed,
    not silently reused (an edit to the optimizer changes the trajectories of the solve stage)."""
    import importlib

    def where(entry: str) -> str:
        package, _, rest = entry.partition("/")
        return os.path.normpath(os.path.join(os.path.dirname(importlib.import_module(package).__file__), rest))

    return source_hash([where(e) for e in STAGE_CODE])
