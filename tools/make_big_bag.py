#!/usr/bin/env python3
"""Make a large simulated bag for replay-throughput and memory benchmarks.

    tools/make_big_bag.py big.mcap                     # 300 000 messages (~40 MB)
    tools/make_big_bag.py huge.mcap --gigabytes 1      # ~1 GB (~7.6 M messages)
    tools/make_big_bag.py big.mcap -- --noise high --dropout 0.3   # extra axbycz_simulate flags

A thin wrapper over `axbycz_simulate --messages N` (exactly N messages; the simulator
picks the number of configurations): three PoseStamped topics, robots at 250 Hz, tracker
at 60 Hz, ground truth beside the bag. Prints the generation speed in messages/s.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from axbycz_calib.apps.simulate import main as simulate

#: Bytes per message in an uncompressed rosbags MCAP of the simulator's three topics
#: (measured: 14 490 445 bytes / 110 565 messages; record + payload + chunk index).
BYTES_PER_MESSAGE = 131.1


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:
        cut = argv.index("--")
        argv, extra = argv[:cut], argv[cut + 1:]
    p = argparse.ArgumentParser(prog="make_big_bag.py", description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="bag path (.mcap file, .db3 file, or a directory)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--messages", type=int, default=None, help="total messages [default: 300000]")
    size.add_argument("--gigabytes", type=float, default=None, help="approximate bag size in GB (1e9 bytes)")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--force", action="store_true", help="overwrite an existing bag")
    args = p.parse_args(argv)
    if args.gigabytes is not None:
        if not args.gigabytes > 0:
            p.error("--gigabytes must be > 0")
        n = math.ceil(args.gigabytes * 1e9 / BYTES_PER_MESSAGE)
    else:
        n = args.messages if args.messages is not None else 300_000
        if n < 1:
            p.error("--messages must be >= 1")
    sim_argv = ["--out", args.out, "--messages", str(n), "--seed", str(args.seed), "--quiet"]
    if args.force:
        sim_argv.append("--force")
    t0 = time.perf_counter()
    rc = simulate(sim_argv + extra)
    if rc == 0:
        out = Path(args.out)
        size_b = sum(f.stat().st_size for f in out.rglob("*")) if out.is_dir() else out.stat().st_size
        dt = time.perf_counter() - t0
        print(f"make_big_bag: {n} messages, {size_b / 1e9:.3f} GB in {dt:.1f} s "
              f"({n / dt:,.0f} messages/s, {size_b / 1e6 / dt:.0f} MB/s including the truth file)")
    return rc


if __name__ == "__main__":
    sys.exit(main())
