"""The exceptions the package raises: one line each, naming what is wrong and where."""

from __future__ import annotations


class UsageError(Exception):
    """A mistake in how a program was started: a command-line flag, a parameter or a params
    file. Programs print it as one line (naming the flag, parameter or file) and exit 2."""


class CalibrationError(ValueError):
    """Base class: input that cannot be calibrated, or a solve that failed.

    The message is a single line a user can act on (it names the sample index, topic or
    file offset where that applies). Nothing else escapes the public API.
    """


class InputError(CalibrationError):
    """The pose arrays are malformed: shape, non-finite values, not rigid transforms."""


class NotEnoughSamplesError(CalibrationError):
    """Fewer samples than the chosen method needs (Section II-D)."""


class DegenerateDataError(CalibrationError):
    """The data cannot determine X, Y, Z (Lemmas 1-5 of Section II-D).

    ``advice`` holds the user-facing sentence of what to change in the data collection.
    """

    def __init__(self, message: str, advice: str = "") -> None:
        super().__init__(message)
        self.advice = advice or message


class ConvergenceError(CalibrationError):
    """The iterative refinement did not converge to a finite answer."""
