"""axbycz_calib: simultaneous hand-eye, tool-flange and robot-robot calibration.

Solves A_i X B_i = Y C_i Z (Wu et al., IEEE T-RO 2016) for X = T_hand_eye,
Y = T_sensorbase_markerbase and Z = T_flange_tool. Public API::

    from axbycz_calib import calibrate, calibrate_cell, cross_validate, CalibrationError
    from axbycz_calib import calibrate_points    # a tracker that measures a point: A X [b; 1] = Y C [z; 1]

``calibrate_cell`` solves a whole cell at once: one sensor robot and K >= 1 marker robots
(one X, a Y_k and Z_k per marker robot).

The package logs with `logging` under the logger ``axbycz_calib`` and configures nothing
(a NullHandler): the node forwards the records to rclpy, `axbycz_offline` prints them.
"""

import logging
from typing import Any

from axbycz_calib.core.errors import (
    CalibrationError,
    ConvergenceError,
    DegenerateDataError,
    InputError,
    NotEnoughSamplesError,
)

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())


def __getattr__(name: str) -> Any:
    """The math of the public API, loaded when first used: a program that only parses its
    command line (``axbycz_offline --help``) loads no numpy or scipy."""
    from axbycz_calib.core import cell, crossval, points, residuals, solver

    api = {"calibrate": solver, "CalibrationResult": solver, "cross_validate": crossval,
           "NoiseModel": residuals, "DEFAULT_NOISE": residuals, "calibrate_points": points,
           "PointCalibrationResult": points, "calibrate_cell": cell, "CellResult": cell}
    if name not in api:
        raise AttributeError(f"module 'axbycz_calib' has no attribute {name!r}")
    value = getattr(api[name], name)
    globals()[name] = value
    return value


__all__ = [
    "calibrate",
    "calibrate_cell",
    "calibrate_points",
    "cross_validate",
    "CalibrationResult",
    "CellResult",
    "PointCalibrationResult",
    "NoiseModel",
    "DEFAULT_NOISE",
    "CalibrationError",
    "InputError",
    "NotEnoughSamplesError",
    "DegenerateDataError",
    "ConvergenceError",
    "__version__",
]
