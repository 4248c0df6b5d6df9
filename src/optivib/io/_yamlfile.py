"""YAML files optivib reads (models, frames): parsed safely, errors as one line with the position."""

from __future__ import annotations

from .._errors import OptivibError

__all__ = ["parse_yaml"]


def parse_yaml(text: str, source: str):
    """``yaml.safe_load(text)``; a syntax error becomes ``OptivibError("<source>: not valid YAML (<problem> at line L, column C)")``."""
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise OptivibError(f"{source}: not valid YAML ({problem}{where})") from None
