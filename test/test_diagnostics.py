"""diagnostics: rates, drops since the last report, silent streams, levels, the message and
the key/value list of the node's /diagnostics report, from given counters (no ROS)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from axbycz_calib.data.diagnostics import ERROR, OK, WARN, Report, Snapshot, diagnose
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline

SETTINGS = Settings.from_params({"samples_file": "", "min_samples": 7})
STATUS = {"capture_mode": "auto", "still": True, "still_for": 1.234, "latest_stamp": 0.0, "pending": 0}


def counters(**kw: int) -> dict[str, int]:
    """The pipeline's real counter names, all 0, then `kw` (dots spelt as '__')."""
    c = dict.fromkeys(Pipeline(SETTINGS).counters(), 0)
    for k, v in kw.items():
        c[k.replace("__", ".")] = v
    return c


def test_first_report_has_no_rates_and_is_ok():
    r = diagnose(10.0, counters(messages__A=500, samples__stored=3), STATUS, SETTINGS)
    assert isinstance(r, Report) and r.level == OK and r.rates == {} and r.new_drops == {} and r.silent == []
    assert r.message == "3 samples (min_samples 7), capture auto"
    v = dict(r.values)
    assert v["rate_hz.A /sensor_robot/flange_pose"] == "n/a"
    assert (v["samples"], v["min_samples"], v["still"], v["still_for_s"], v["solving"]) == ("3", "7", "True",
                                                                                            "1.23", "False")
    assert v["messages.A"] == "500" and "last.answer" not in v
    assert all(isinstance(k, str) and isinstance(x, str) for k, x in r.values)


def test_rates_and_new_drops_since_the_previous_report():
    old = counters(messages__A=100, messages__B=40, messages__C=100, dropped__A__non_finite=2)
    new = counters(messages__A=600, messages__B=160, messages__C=350, dropped__A__non_finite=5,
                   dropped__C__frame_id=1)
    r = diagnose(12.0, new, STATUS, SETTINGS, Snapshot(10.0, old), solving=True)
    assert r.rates == {"A": 250.0, "B": 60.0, "C": 125.0}
    assert r.new_drops == {"A.non_finite": 3, "C.frame_id": 1}
    assert r.level == WARN
    assert r.message == ("0 samples (min_samples 7), capture auto; "
                         "poses dropped since the last report: A.non_finite 3, C.frame_id 1")
    v = dict(r.values)
    assert v["rate_hz.B /tracker/marker_pose"] == "60.0" and v["solving"] == "True"


def test_a_silent_stream_warns_naming_its_topic():
    old = counters(messages__A=100, messages__B=40, messages__C=100)
    new = counters(messages__A=200, messages__B=40, messages__C=200)
    r = diagnose(11.0, new, STATUS, SETTINGS, Snapshot(10.0, old))
    assert r.silent == ["B"] and r.level == WARN
    assert r.message.endswith("; no messages on /tracker/marker_pose")
    # the same clock reading twice: no rates, so nothing is called silent
    same = diagnose(10.0, new, STATUS, SETTINGS, Snapshot(10.0, old))
    assert same.rates == {} and same.silent == [] and same.level == OK


def test_write_errors_are_an_error_and_stay_one_with_a_full_store():
    c = counters(samples__write_errors=2, samples__refused_full=1, samples__stored=2000)
    r = diagnose(5.0, c, STATUS, SETTINGS)
    assert r.level == ERROR
    assert r.message == ("2000 samples (min_samples 7), capture auto; 2 samples could not be written; "
                         "max_samples reached")
    full = diagnose(5.0, counters(samples__refused_full=4), STATUS, SETTINGS)
    assert full.level == WARN and full.message.endswith("; max_samples reached")


@dataclass
class _Last:
    residuals: dict = field(default_factory=lambda: {"rotation_rms": math.radians(0.5), "translation_rms": 0.0012})
    inliers: int = 9
    samples_used: int = 10
    observability: dict | None = field(default_factory=lambda: {"rotation_condition": 12.3456})


def test_the_last_calibration_is_listed():
    r = diagnose(1.0, counters(), STATUS, SETTINGS, last=_Last(), last_answer="calibrated: X ...")
    v = dict(r.values)
    assert v["last.residual_rms_deg"] == "0.5000" and v["last.residual_rms_mm"] == "1.200"
    assert v["last.inliers"] == "9/10" and v["last.observability.rotation_condition"] == "12.35"
    assert "last.observability.translation_condition" not in v and v["last.answer"] == "calibrated: X ..."
    assert [k for k, _ in r.values][-1] == "last.answer"
    none = diagnose(1.0, counters(), STATUS, SETTINGS, last=_Last(residuals={}, observability=None))
    assert dict(none.values)["last.residual_rms_deg"] == "nan"


def test_key_order_is_fixed_then_counters_sorted():
    keys = [k for k, _ in diagnose(1.0, counters(), STATUS, SETTINGS).values]
    assert keys[:6] == ["samples", "min_samples", "capture_mode", "still", "still_for_s", "solving"]
    assert keys[6:9] == ["rate_hz.A /sensor_robot/flange_pose", "rate_hz.B /tracker/marker_pose",
                         "rate_hz.C /marker_robot/flange_pose"]
    assert keys[9:] == sorted(keys[9:]) and len(keys[9:]) == len(counters())

