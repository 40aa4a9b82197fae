"""The data layer's errors: a parameter or params file that cannot be used (`ParamsError`),
a samples file that cannot be read or written (`StoreError`).

Both are `CalibrationError`s, the one error the programs and the public API catch for bad
input (one line, exit 2); catch these to tell the two apart.
"""

from __future__ import annotations

from axbycz_calib.core.errors import CalibrationError

__all__ = ["ParamsError", "StoreError"]


class ParamsError(CalibrationError):
    """A parameter value, a cross-parameter rule or a params file is refused (the message
    names the file, the section or key, and the reason)."""


class StoreError(CalibrationError):
    """A samples file cannot be read, parsed or written (the message names the file and the
    line or sample)."""
