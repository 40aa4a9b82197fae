"""A ROS_DOMAIN_ID no other session on this machine holds: the demo, the tests and the
node benchmark each run their DDS traffic in a domain of their own.

The claim is an flock on /tmp/axbycz_ros_domain_<id>.lock (or $AXBYCZ_DOMAIN_LOCK_DIR),
held for the life of the process and released by the kernel when it exits, even on
SIGKILL; a lock file another user left is locked read-only. Ids 1..101 are valid with
Fast DDS' default port mapping on Linux.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import random
from collections.abc import Iterable
from pathlib import Path
from typing import IO

__all__ = ["claim_domain"]


def claim_domain(ids: Iterable[int] = range(1, 102), forced: int | None = None) -> tuple[int, IO | None]:
    """(domain id, lock handle to keep open): a random free id of `ids`, or `forced`
    (no lock taken). When every id is locked, a random one unlocked."""
    if forced is not None:
        return int(forced), None
    lock_dir = Path(os.environ.get("AXBYCZ_DOMAIN_LOCK_DIR", "/tmp"))
    candidates = list(ids)
    random.SystemRandom().shuffle(candidates)
    for domain in candidates:
        try:
            handle = _open_lock(lock_dir / f"axbycz_ros_domain_{domain}.lock")
        except OSError:  # neither writable nor readable by this user: leave that id alone
            continue
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        return domain, handle
    return candidates[0], None


def _open_lock(path: Path) -> IO[str]:
    """`path` opened for flock: created shareable (mode 666, so that another user's run locks
    the same file), or read-only when it is another user's (flock needs no write access)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    except PermissionError:
        return open(path)
    with contextlib.suppress(OSError):
        os.fchmod(fd, 0o666)
    return os.fdopen(fd, "a")
