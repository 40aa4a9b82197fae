"""The root of the file layer's errors: `BagError`, a bag that cannot be read or used.

Owns only the exception: a bag that is unreadable, empty, or lacks its pose topics is an
input problem of its own (not malformed pose arrays), one line naming the file, the topic
or the byte offset; programs print it and exit 2.
"""

from __future__ import annotations

from axbycz_calib.core.errors import InputError

__all__ = ["BagError"]


class BagError(InputError):
    """A bag cannot be used: unreadable, empty, damaged beyond use, or missing / mistyped
    topics. The message is one line naming the file (and topic, offset) at fault (exit 2)."""
