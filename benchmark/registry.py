"""Finding planners by name: entry points of group ``seeder.planners``, or ``module:factory`` /
``path/to/file.py:factory`` for code that is not installed. A factory takes keyword arguments
(``--planner-arg key=value``) and returns an object with ``plan(query)``.

A factory's arguments are read from its signature; one that passes ``**args`` on says where with
:func:`forwards`, and a class's ``**kw`` go up its ``__init__`` chain, so the listing shows every
argument with its default and a wrong key is named with the valid ones before anything is built.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import importlib.util
import inspect
import json
import os
import subprocess
import sys
from collections.abc import Callable
from importlib.metadata import entry_points

GROUP = "seeder.planners"
REQUIRED = inspect.Parameter.empty  # the default of an argument that has none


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


def forwards(*targets: Callable | str):
    """Mark a factory (or an ``__init__``) whose ``**args`` go on to ``targets`` — callables, or
    ``"module:attr"`` names resolved when asked — so their keyword arguments count as its own."""
    def mark(fn):
        fn.forwards_to = targets
        return fn
    return mark


def _resolve(target: Callable | str) -> Callable:
    if isinstance(target, str):
        module, attr = target.split(":")
        return getattr(importlib.import_module(module), attr)
    return target


def arguments(target: Callable, top: bool = True) -> dict[str, object] | None:
    """The keyword arguments a factory or class takes, name -> default (:data:`REQUIRED` for none),
    following ``**args`` into what :func:`forwards` declares and a class's ``**kw`` up its ``__init__``
    chain. Parameters without a default of a callable forwarded to are the forwarder's to fill, not
    listed. None where some ``**args`` go on undeclared (any key may be right)."""
    if isinstance(target, type) and dataclasses.is_dataclass(target):
        return {f.name: f.default if f.default is not dataclasses.MISSING else f.default_factory()
                for f in dataclasses.fields(target)
                if f.init and (f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING)}
    chain = [vars(c)["__init__"] for c in target.__mro__ if "__init__" in vars(c)] if isinstance(target, type) \
        else [target]
    out: dict[str, object] = {}
    for fn in chain:
        if fn is object.__init__:
            return out
        try:
            params = list(inspect.signature(fn).parameters.values())
        except (TypeError, ValueError):  # a builtin without a signature
            return None
        for p in params:
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self" and \
                    (top or p.default is not p.empty):
                out.setdefault(p.name, p.default)
        top = False
        if not any(p.kind == p.VAR_KEYWORD for p in params):
            return out
        declared = getattr(fn, "forwards_to", ())
        for t in declared:
            more = arguments(_resolve(t), top=False)
            if more is None:
                return None
            for k, v in more.items():
                out.setdefault(k, v)
        if declared:
            return out
        if not isinstance(target, type):  # a function passing **args on to somewhere unsaid
            return None
    return out


def check_args(spec: str, args: dict, factory: Callable | None = None) -> None:
    """Raise a one-line ValueError when ``args`` holds a key planner ``spec`` does not take, naming the
    ones it does (nothing is checked where :func:`arguments` cannot tell). Without ``factory``, a
    planner that is not installed is imported in a child process (:func:`argument_names`)."""
    if factory is not None:
        known = arguments(factory)
    elif spec in installed():
        known = arguments(load_factory(spec))
    else:
        known = argument_names(spec)
    bad = [] if known is None else sorted(set(args) - set(known))
    if bad:
        raise ValueError(f"planner {spec!r} takes no argument {', '.join(map(repr, bad))}; "
                         f"its arguments: {', '.join(known) or 'none'}")


IMPORT_TIMEOUT = 300.0  # [s] for a plugin's import in argument_names; torch alone can take a minute on a busy host


def argument_names(spec: str) -> list[str] | None:
    """The keys of :func:`arguments` for planner ``spec``, read in a child python, so a plugin whose import
    exits, crashes or hangs is a one-line ValueError here rather than the caller's own exit."""
    code = "import sys; from benchmark.registry import _print_argument_names; _print_argument_names(sys.argv[1])"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}  # this process's modules
    try:
        done = subprocess.run([sys.executable, "-c", code, spec], capture_output=True, text=True, env=env,
                              timeout=IMPORT_TIMEOUT)
    except subprocess.TimeoutExpired:
        raise ValueError(f"planner {spec!r}: loading it took over {IMPORT_TIMEOUT:g} s") from None
    lines = done.stdout.splitlines()
    if not lines or not lines[-1].startswith(_RESULT):
        why = (done.stderr.strip().splitlines() or [""])[-1][:300]
        raise ValueError(f"planner {spec!r}: loading it ended the process (exit status {done.returncode})"
                         + (f": {why}" if why else ""))
    result = json.loads(lines[-1][len(_RESULT):])
    if "error" in result:
        raise ValueError(result["error"])
    return result["names"]


_RESULT = "seeder-planner-arguments: "  # marks the child's answer among whatever the plugin prints


def _print_argument_names(spec: str) -> None:
    """The child side of :func:`argument_names`: one marked JSON line, the names or the load error."""
    try:
        known = arguments(load_factory(spec))
        result = {"names": None if known is None else list(known)}
    except (ValueError, OSError, ImportError) as e:
        result = {"error": str(e)}
    except Exception as e:  # a plugin's own failure at import: named, in one line
        result = {"error": f"planner {spec!r}: {type(e).__name__}: {e}"}
    print("\n" + _RESULT + json.dumps(result), flush=True)


def argument_text(name: str) -> str:
    """An installed planner's arguments with their defaults, for the listing (or why it cannot say)."""
    try:
        known = arguments(load_factory(name))
    except Exception as e:  # a broken plugin is listed, not fatal
        return f"(cannot load: {type(e).__name__}: {e})"
    if known is None:
        return "(keyword arguments not declared)"

    def value(v):
        if v is REQUIRED:
            return " (required)"
        return f"={type(v).__name__}(...)" if dataclasses.is_dataclass(v) else f"={v!r}"

    return ", ".join(f"{k}{value(v)}" for k, v in known.items()) or "(no arguments)"


def make_planner(spec: str, args: dict | None = None):
    """Build a planner; it must have a ``plan`` method."""
    factory = load_factory(spec)
    check_args(spec, args or {}, factory)
    planner = factory(**(args or {}))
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


def default_label(spec: str, args: dict) -> str:
    """A configuration's name in results when none is given: :func:`config_name` with absolute paths
    (a planner file, a checkpoint) cut to their file names, so a label carries no home folder."""
    def short(v):
        return os.path.basename(v) if isinstance(v, str) and os.path.isabs(v) else v

    return config_name(short(spec), {k: short(v) for k, v in args.items()})


def describe(name: str) -> str:
    """First docstring line of an installed planner's factory (or why it cannot be loaded)."""
    try:
        doc = load_factory(name).__doc__ or ""
    except Exception as e:  # a broken plugin is listed, not fatal
        return f"(cannot load: {type(e).__name__}: {e})"
    return doc.strip().splitlines()[0] if doc.strip() else ""
