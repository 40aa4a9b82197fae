"""Named calibrations: results kept under ``$ROS_HOME/axbycz_calib/<name>.yaml`` (ROS_HOME
defaults to ``~/.ros``, as ROS does) so that ``axbycz_publish result:=<name>`` restores one
at boot. Storing one writes it atomically (`result.write_result`; the name's file exists at
every moment) and keeps the one it replaces as ``<name>.prev.yaml``; `resolve` turns a
``result`` argument -- a path or a bare name -- into the file to read.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from axbycz_calib.data.params import ros_home
from axbycz_calib.data.yaml_file import write_text_atomic
from axbycz_calib.io.urdf import write_result_files

__all__ = ["ros_home", "store_dir", "check_name", "named_path", "store_named", "resolve"]

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def store_dir(env: Mapping[str, str] | None = None) -> Path:
    """Where named calibrations live: $ROS_HOME/axbycz_calib."""
    return ros_home(env) / "axbycz_calib"


def check_name(name: str) -> str | None:
    """Why `name` cannot name a calibration (one line), or None."""
    if not _NAME.match(name) or name.endswith((".yaml", ".yml")) or name.endswith(".prev"):
        return (f"calibration name {name!r}: letters, digits, '_', '-' and '.' only, not starting with "
                "'.' or '-', without a .yaml ending or a .prev suffix")
    return None


def named_path(name: str, env: Mapping[str, str] | None = None) -> Path:
    return store_dir(env) / f"{name}.yaml"


def store_named(name: str, record: Any, env: Mapping[str, str] | None = None,
                write: Callable[[Path, Any], list[Path]] = write_result_files) -> Path:
    """Write `record` as calibration `name` (atomically, with its .xacro and .urdf; the
    previous result becomes <name>.prev.yaml). ValueError for a bad name, OSError when it
    cannot be written. `write`: what writes the record's files (a cell's:
    `cell_result.write_cell_result`)."""
    reason = check_name(name)
    if reason:
        raise ValueError(reason)
    path = named_path(name, env)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        # Copied, not moved: <name>.yaml exists at every moment (a boot in between finds it).
        write_text_atomic(path.with_name(f"{name}.prev.yaml"), path.read_text(encoding="utf-8"))
    return write(path, record)[0]


def resolve(result: str, env: Mapping[str, str] | None = None) -> Path:
    """The file a ``result`` argument means: an existing path, anything with a '/' or a
    .yaml/.yml ending as a path, else the stored calibration of that name."""
    p = Path(result).expanduser()
    if p.exists() or "/" in result or result.endswith((".yaml", ".yml")) or check_name(result):
        return p
    return named_path(result, env)
