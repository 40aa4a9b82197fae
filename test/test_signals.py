"""`ros.signals.StopSignals` under a storm of SIGINT/SIGTERM, without rclpy: the handler must
be safe to re-enter. A handler that called ``threading.Event.set`` deadlocked when a second
signal landed inside the first one's ``set`` (its lock held by the frame it interrupted;
seen in CI as a node that printed "stopped:" and never exited), or died of RecursionError
here under a storm.

The child is kept to one thread (no OpenBLAS workers): a signal delivered to another thread
can lose CPython's wake-up of the main thread's handler until something else checks for
signals (seen here: 4 of 20 busy-loop children never ran the handler; 0 of 60 with one
thread). The node's main thread is not woken that way: rclpy's C handler ends its spin.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

CHILD = r"""
import time
from axbycz_calib.ros.signals import StopSignals
stop = StopSignals().install()
print("up", flush=True)
end = None
while end is None or time.monotonic() < end:  # busy: signals land between any two bytecodes
    if stop.requested and end is None:
        end = time.monotonic() + 1.0
stop.ignore()
print("done", flush=True)
"""


def test_a_storm_of_signals_leaves_the_program_running_to_a_clean_exit():
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    p = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env)
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "up"
        sent, start = 0, time.monotonic()
        while time.monotonic() - start < 0.5 and p.poll() is None:
            os.kill(p.pid, signal.SIGTERM if sent % 2 else signal.SIGINT)
            sent += 1
        out, err = p.communicate(timeout=20)
    finally:
        p.kill()
    print(f"{sent} signals sent")
    assert sent > 1000
    assert p.returncode == 0, err[-2000:]
    assert out.strip() == "done" and "Error" not in err
