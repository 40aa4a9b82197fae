"""Reading a YAML file (a params file, a result file) with one-line errors that name the
file and, for a syntax error, the line and column."""

from __future__ import annotations

import os
from typing import Any

import yaml

from axbycz_calib.core.errors import CalibrationError

__all__ = ["read_yaml"]


def read_yaml(path: str | os.PathLike[str], what: str, error: type[CalibrationError] = CalibrationError) -> Any:
    """The document in ``path``; ``error`` ("PATH: cannot read WHAT: ..." or "PATH: not valid
    YAML at line L, column C: ...") when the file cannot be read or parsed."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise error(f"{path}: not valid YAML{where}: {problem}") from None
