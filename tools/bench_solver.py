"""Time per solve of `calibrate` on the paper's protocol: the table of the README.

Prints, for m = 100, 1 000 and 10 000 (``--ms``) on `sim.paper.paper_samples` data
(``--level``, default high noise; one data set per m from ``--seed``), the median wall and
CPU time of ``--repeats`` solves of:

* ``default``  — ``calibrate(A, B, C)`` (joint method, closed-form start),
* ``paper``    — ``calibrate(A, B, C, method="paper")``,
* ``ransac``   — ``calibrate(A, B, C, robust="ransac", seed=0)``,
* ``warm``     — ``calibrate(A, B, C, init=(X, Y, Z))`` started from the default answer
  on the same samples minus the newest one (the per-capture running estimate).

Run with ``OMP_NUM_THREADS=1`` for single-core figures; the load average is printed
because a shared machine inflates every figure (``--rounds 3`` repeats the table and keeps
each cell's lowest median). Never asserted by a test. To time another checkout (e.g. the
code before a change), put its package first on the path from outside the repository:
``cd /tmp && PYTHONPATH=/path/to/checkout python /path/to/tools/bench_solver.py``.

    .venv/bin/python tools/bench_solver.py [--repeats 15] [--rounds 3] [--ms 100,1000,10000]
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from axbycz_calib.core.solver import calibrate
from axbycz_calib.sim.paper import paper_samples


def _time(fn: Callable[[], Any], repeats: int) -> tuple[float, float]:
    fn()  # warm-up: imports, caches
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ms", default="100,1000,10000", help="comma-separated sample counts")
    p.add_argument("--repeats", type=int, default=15, help="solves per (method, m); the median is printed")
    p.add_argument("--ransac-repeats", type=int, default=5, help="solves per m for ransac (slower)")
    p.add_argument("--level", default="high", help="noise level of Table II: low, medium, high")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--methods", default="default,paper,ransac,warm")
    p.add_argument("--rounds", type=int, default=1,
                   help="repeat the whole table; each cell shows the lowest of the rounds' medians "
                   "(a shared machine's load comes and goes)")
    a = p.parse_args(argv)
    ms = [int(x) for x in a.ms.split(",")]
    methods = a.methods.split(",")
    print(f"load average before: {' / '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} cores; "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")
    cells: dict[tuple[str, int], list[tuple[float, float, int]]] = {}
    for _ in range(a.rounds):
        for name in methods:
            for m in ms:
                d = paper_samples(np.random.default_rng([a.seed, m]), m, a.level)
                A, B, C = d.A, d.B, d.C
                n = a.repeats
                kw: dict[str, Any] = {}
                if name == "paper":
                    kw = {"method": "paper"}
                elif name == "ransac":
                    n = a.ransac_repeats
                    kw = {"robust": "ransac", "seed": 0}
                elif name == "warm":
                    prev = calibrate(A[:-1], B[:-1], C[:-1])
                    kw = {"init": (prev.X, prev.Y, prev.Z)}
                elif name != "default":
                    p.error(f"unknown method {name!r}")
                wall, cpu = _time(functools.partial(calibrate, A, B, C, **kw), n)
                cells.setdefault((name, m), []).append((wall, cpu, n))
    label = f"lowest of {a.rounds} rounds' medians" if a.rounds > 1 else "median"
    print(f"| method | m | wall ms ({label}) | CPU ms ({label}) | repeats |")
    print("| --- | --- | --- | --- | --- |")
    for (name, m), runs in cells.items():
        wall = min(r[0] for r in runs)
        cpu = min(r[1] for r in runs)
        print(f"| {name} | {m} | {1e3 * wall:.1f} | {1e3 * cpu:.1f} | {runs[0][2]} x {len(runs)} |", flush=True)
    print(f"load average after: {' / '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
