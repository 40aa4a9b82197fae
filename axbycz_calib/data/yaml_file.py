"""Reading a YAML file (a params file, a result file) with one-line errors that name the
file and, for a syntax error, the line and column; writing a text file atomically."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

import yaml

from axbycz_calib.core.errors import CalibrationError

__all__ = ["read_yaml", "write_text_atomic"]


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


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write `text` to `path` through a temp file, fsync and rename: a reader sees the old
    file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # A plain open (not mkstemp) so the file gets the user's umask, like any other output.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path
