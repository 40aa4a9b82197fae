"""The content of the node's ``/diagnostics`` report, as plain data (no ROS).

`diagnose` turns the pipeline's counters and capture status, the counters of the previous
report and the last calibration into a `Report`: message rates per stream, poses dropped
since the previous report, streams gone silent, the level (OK, WARN, ERROR), the one-line
message and the key/value list. The node only copies a `Report` into a
diagnostic_msgs/DiagnosticArray.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from axbycz_calib.data.params import Settings

__all__ = ["OK", "WARN", "ERROR", "Snapshot", "Report", "diagnose"]

#: The levels of diagnostic_msgs/DiagnosticStatus.
OK, WARN, ERROR = 0, 1, 2

STREAMS = ("A", "B", "C")


class Snapshot(NamedTuple):
    """The pipeline's counters at one report (`time` in s of the node's clock)."""

    time: float
    counters: Mapping[str, int]


class LastResult(Protocol):
    """What a report shows of the last calibration (an io.result.ResultRecord)."""

    @property
    def residuals(self) -> Mapping[str, float]: ...
    @property
    def inliers(self) -> int | None: ...
    @property
    def samples_used(self) -> int | None: ...
    @property
    def observability(self) -> Mapping[str, Any] | None: ...


@dataclass(frozen=True)
class Report:
    """One diagnostics report. `rates` (messages/s per stream) and `new_drops` ("A.non_finite"
    -> count) are since the previous report, empty on the first; `values` are the key/value
    pairs of the status, as text."""

    level: int
    message: str
    values: list[tuple[str, str]] = field(default_factory=list)
    rates: dict[str, float] = field(default_factory=dict)
    new_drops: dict[str, int] = field(default_factory=dict)
    silent: list[str] = field(default_factory=list)


def diagnose(
    now: float,
    counters: Mapping[str, int],
    status: Mapping[str, Any],
    settings: Settings,
    previous: Snapshot | None = None,
    *,
    solving: bool = False,
    last: LastResult | None = None,
    last_answer: str = "",
    guidance: Any = None,
    drift: Any = None,
) -> Report:
    """The report at time `now` (s) from `Pipeline.counters()` and `Pipeline.status()`.

    WARN when poses were dropped since `previous` or a stream sent nothing since then
    (needs a `previous` report earlier than `now`), or max_samples was reached; ERROR when
    samples could not be written. `guidance` (a `data.guidance.Guidance`) adds
    ``predicted_sigma.X_deg``, ``predicted_sigma.X_mm``, ... and ``hint``; `drift` (a
    `data.drift_watch.Watch`) its ``drift.*`` values, and its level: WARN while suspect,
    ERROR once moved.
    """
    c = counters
    rates: dict[str, float] = {}
    new_drops: dict[str, int] = {}
    if previous is not None and now > previous.time:
        dt, old = now - previous.time, previous.counters
        for k in STREAMS:
            rates[k] = (c[f"messages.{k}"] - old[f"messages.{k}"]) / dt
        new_drops = {k[len("dropped."):]: v - old.get(k, 0) for k, v in c.items()
                     if k.startswith("dropped.") and v > old.get(k, 0)}
    n = c["samples.stored"]
    level = OK
    problems = []
    if new_drops:
        level = WARN
        problems.append("poses dropped since the last report: "
                        + ", ".join(f"{k} {v}" for k, v in sorted(new_drops.items())))
    silent = [k for k in STREAMS if rates and rates.get(k, 0.0) == 0.0]
    if silent:
        level = WARN
        problems.append("no messages on " + ", ".join(settings.inputs[k] for k in silent))
    if c["samples.write_errors"]:
        level = ERROR
        problems.append(f"{c['samples.write_errors']} samples could not be written")
    if c["samples.refused_full"]:
        level = max(level, WARN)
        problems.append("max_samples reached")
    if drift is not None and drift.level > OK:
        level = max(level, drift.level)
        st = drift.status
        problems.append(f"drift watch: {st.transform} {st.state}")
    message = f"{n} samples (min_samples {settings.min_samples}), capture {status['capture_mode']}"
    if problems:
        message += "; " + "; ".join(problems)

    values: list[tuple[str, Any]] = [
        ("samples", n), ("min_samples", settings.min_samples), ("capture_mode", status["capture_mode"]),
        ("still", status["still"]), ("still_for_s", f"{status['still_for']:.2f}"), ("solving", solving),
    ]
    for k in STREAMS:
        values.append((f"rate_hz.{k} {settings.inputs[k]}", f"{rates[k]:.1f}" if k in rates else "n/a"))
    values += sorted(c.items())
    if guidance is not None:
        values += guidance.values()
    if drift is not None:
        values += drift.values()
    if last is not None:
        r = last.residuals
        values += [
            ("last.residual_rms_deg", f"{math.degrees(r.get('rotation_rms', float('nan'))):.4f}"),
            ("last.residual_rms_mm", f"{r.get('translation_rms', float('nan')) * 1000:.3f}"),
            ("last.inliers", f"{last.inliers}/{last.samples_used}"),
        ]
        obs = last.observability or {}
        for key in ("rotation_condition", "translation_condition"):
            if key in obs:
                values.append((f"last.observability.{key}", f"{obs[key]:.4g}"))
        values.append(("last.answer", last_answer))
    return Report(level, message, [(str(k), str(v)) for k, v in values], rates, new_drops, silent)
