"""Finding planners by name: entry points of group ``seeder.planners``, or ``module:factory`` /
``path/to/file.py:factory`` for code that is not installed. A factory takes keyword arguments
(``--planner-arg key=value``) and returns an object with ``plan(query)``."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import os
from collections.abc import Callable
from importlib.metadata import entry_points

GROUP = "seeder.planners"


def installed() -> dict[str, str]:
    """Installed planner names -> ``module:attr`` targets, sorted by name."""
    return {ep.name: ep.value for ep in sorted(entry_points(group=GROUP), key=lambda e: e.name)}


def load_factory(spec: str) -> Callable[..., object]:
    """The factory for ``spec``: an installed name, ``package.module:factory`` or ``file.py:factory``."""
    known = installed()
    target = known.get(spec, spec)
    if ":" not in target:
        raise ValueError(f"unknown planner {spec!r}: expected one of {', '.join(known)} "
                         "or package.module:factory")
    module_name, attr = target.rsplit(":", 1)
    if module_name.endswith(".py"):
        if not os.path.exists(module_name):
            raise FileNotFoundError(f"planner file not found: {module_name}")
        mspec = importlib.util.spec_from_file_location(os.path.basename(module_name)[:-3], module_name)
        module = importlib.util.module_from_spec(mspec)
        mspec.loader.exec_module(module)
    else:
        module = importlib.import_module(module_name)
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"planner {spec!r}: {module_name} has no callable {attr!r}")
    return factory


def make_planner(spec: str, args: dict | None = None):
    """Build a planner; it must have a ``plan`` method."""
    planner = load_factory(spec)(**(args or {}))
    if not callable(getattr(planner, "plan", None)):
        raise TypeError(f"planner {spec!r} built a {type(planner).__name__} without a plan(query) method")
    return planner


def parse_args(pairs: list[str]) -> dict:
    """``["attempts=10", "name=fast"]`` -> ``{"attempts": 10, "name": "fast"}`` (Python literals, else text)."""
    out = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"planner argument {pair!r}: expected key=value with key a Python identifier")
        try:
            out[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            out[key] = text
    return out


def config_name(spec: str, args: dict) -> str:
    """The planner as named on the command line with its arguments: ``optimizer(attempts=10)``."""
    if not args:
        return spec
    return f"{spec}({', '.join(f'{k}={args[k]!r}' for k in sorted(args))})"


def describe(name: str) -> str:
    """First docstring line of an installed planner's factory (or why it cannot be loaded)."""
    try:
        doc = load_factory(name).__doc__ or ""
    except Exception as e:  # a broken plugin is listed, not fatal
        return f"(cannot load: {type(e).__name__}: {e})"
    return doc.strip().splitlines()[0] if doc.strip() else ""
