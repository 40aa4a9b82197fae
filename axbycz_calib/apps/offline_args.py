"""The command line of `axbycz_offline` and its console script, light enough to answer
``--help`` and a usage error without loading numpy, scipy, rosbags or the replay.

Owns: `build_parser` (every flag), the exit codes, and `main`, which parses the command
line first and only then loads `apps.offline` (the replay) to run it.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

__all__ = ["PROG", "EXIT_OK", "EXIT_INTERNAL", "EXIT_USAGE", "EXIT_DATA", "build_parser", "main"]

PROG = "axbycz_offline"
EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_DATA = 3


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description=(
            "Replay rosbag2 bags (MCAP or sqlite3 .db3) of the three pose streams (topics or tf) "
            "through the calibration node's pipeline and solve AXB = YCZ for the hand-eye X, "
            "robot-robot Y and tool-flange Z transforms."
        ),
        epilog="Exit codes: 0 success, 2 bad usage or unreadable input, 3 not enough or degenerate data, "
        "4 --verify: the calibration is not consistent with the samples. "
        "See docs/OFFLINE.md.",
    )
    p.add_argument("bags", nargs="+", metavar="BAG",
                   help="rosbag2 folder (with metadata.yaml), .mcap or .db3 file; several are merged by log time; "
                   "or the node's samples files (.jsonl, removal records applied), replayed sample by sample")
    p.add_argument("--params", metavar="YAML",
                   help="the node's ROS params file (axbycz_calibration: ros__parameters:): topics, "
                   "frames, pipeline and solver settings; defaults without it")
    p.add_argument("--namespace", metavar="NS", help="the node's namespace: which section of a params file with "
                   "sections for several namespaced nodes applies (as rcl resolves them for /NS/axbycz_calibration)")
    p.add_argument("--output", "-o", metavar="YAML", help="write the result file here")
    p.add_argument("--report", metavar="PNG", help="write the report figure here (needs matplotlib)")
    p.add_argument("--tf-bag", metavar="MCAP", help="write X, Y, Z as /tf_static into this MCAP file")
    p.add_argument("--marker-robots", metavar="NAMES", default=None,
                   help="a cell: the extra marker robots (comma-separated names) besides the params' one, each on "
                   "/<name>/flange_pose and /tracker/<name>/marker_pose (frame <name>_base); one solve for all, "
                   "the result one section per robot (--samples: the cell's samples file, version 2)")
    p.add_argument("--samples", metavar="JSONL",
                   help="also write the captured samples to this samples file (the node's format)")
    p.add_argument("--previous", metavar="YAML",
                   help="a previous result file: report how far X, Y, Z moved since, against their 1-sigma")
    p.add_argument("--method", choices=("joint", "paper"), help="solver method (overrides the params file)")
    p.add_argument("--robust", choices=("none", "ransac"), help="outlier rejection (overrides the params file)")
    p.add_argument("--capture-mode", choices=("auto", "continuous"),
                   help="which moments become samples (overrides the params file)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override any parameter, e.g. --set min_samples=20 (YAML value syntax; repeatable)")
    p.add_argument("--start", type=float, metavar="S",
                   help="skip the first S seconds (log time, from the first message of all bags)")
    p.add_argument("--end", type=float, metavar="S",
                   help="stop at S seconds (log time, from the first message of all bags)")
    p.add_argument("--info", action="store_true",
                   help="only list the bags' topics (type, count, rate) and their tf tree (parent -> child, "
                   "static or dynamic, rate), to choose the A, B, C topics or frames")
    p.add_argument("--verify", metavar="RESULT",
                   help="score the samples against a stored calibration (a result file or a calibration name) "
                   "instead of solving: the consistency test and what moved, the drift watch's alarms; exit 0 "
                   "consistent, 4 not")
    p.add_argument("--repair", action="store_true",
                   help="with --verify: refit only the moved transform from the samples after the change, the "
                   "other two held at RESULT's values (written with --output)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no summary; errors only")
    p.add_argument("--verbose", "-v", action="store_true", help="also print every captured sample")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``axbycz_offline``: the command line parsed (``--help``, a usage error:
    exit here), then the replay loaded and run (`apps.offline.run_args`)."""
    args = build_parser().parse_args(argv)
    from axbycz_calib.apps import offline  # numpy, scipy, rosbags: only once there is work

    return offline.run_args(args)
