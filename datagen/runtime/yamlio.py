"""Reading a user's YAML file: safe loading only, and a one-line error that says where it broke."""

from __future__ import annotations


def read_yaml(path: str):
    """The document in ``path`` (``yaml.safe_load``: plain data, never objects). Raises ValueError
    ``"<path> is not valid YAML at line N: <problem>"`` for a file that does not parse."""
    import yaml

    try:
        with open(path) as fh:
            return yaml.safe_load(fh)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ValueError(f"{path} is not valid YAML{where}: {getattr(e, 'problem', e)}") from None
